"""``python -m omnirobot.cli``."""

from omnirobot.cli.app import main

main()
