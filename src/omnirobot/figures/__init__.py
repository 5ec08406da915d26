"""omnirobot.figures"""
