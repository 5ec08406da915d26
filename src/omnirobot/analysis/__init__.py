"""omnirobot.analysis"""
