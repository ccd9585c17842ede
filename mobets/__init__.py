"""mobets: a hardware-in-the-loop control stack for the Mob-ETS mobile manipulator."""

__version__ = "0.1.0"
