"""omnirobot.experiments"""
