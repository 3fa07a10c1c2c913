"""hidyn.experiments"""
