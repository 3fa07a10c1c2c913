"""hidyn.tasks"""
