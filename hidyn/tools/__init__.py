"""hidyn.tools"""
