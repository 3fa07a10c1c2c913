"""hidyn.controller"""
