"""hidyn.model"""
