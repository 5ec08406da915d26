"""omnirobot.sim"""
