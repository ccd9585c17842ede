"""Lab tools: find, set up, check, jog and bench the robot, on the drivers `mobets run` uses.

Each tool is a module with a pure core (what it found, as frozen dataclasses) and a
printer; the command line (mobets/lab_cli.py) only parses options and picks the printer.
"""
