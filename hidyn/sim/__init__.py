"""hidyn.sim"""
