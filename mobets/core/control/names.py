"""The control laws by name, import-light: the command line lists them without loading
pinocchio and numba (law.py checks that these are its laws)."""

CONTROLLER_NAMES = ("eso-nftsm", "nftsm")
