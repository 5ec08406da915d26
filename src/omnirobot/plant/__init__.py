"""omnirobot.plant"""
