"""omnirobot.control"""
