"""mobets' messages on stderr through `logging`: one handler, the `mobets: warning: ...`
style, and one verbosity for every command (`--quiet`: warnings and errors only;
`--verbose`: the details too). A command's own logger names it: `mobets emulate: ...`.

stdout is for results (a summary, a table, JSON); everything said along the way, the
progress line included, goes to stderr.
"""

from __future__ import annotations

import logging
import sys

ROOT = "mobets"
QUIET, NORMAL, VERBOSE = logging.WARNING, logging.INFO, logging.DEBUG


class _Style(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        if getattr(record, "raw", False):  # a line already in the style (the loop monitor's)
            return record.getMessage()
        who = record.name.replace(".", " ")
        label = getattr(record, "label", None)  # an outcome's own word: "safe stop", "emulator lag"
        level = f"{label}: " if label else f"{record.levelname.lower()}: " if record.levelno >= logging.WARNING else ""
        return f"{who}: {level}{record.getMessage()}"


def configure(level: int = NORMAL) -> None:
    """The one handler, on the stderr of now (a test's capture, a redirected file)."""
    logger = logging.getLogger(ROOT)
    for old in list(logger.handlers):
        logger.removeHandler(old)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Style())
    logger.addHandler(handler)
    logger.setLevel(level)
    logger.propagate = False


def get(name: str | None = None) -> logging.Logger:
    """`mobets` or `mobets.<command>`."""
    return logging.getLogger(ROOT if name is None else f"{ROOT}.{name}")


def quiet() -> bool:
    return logging.getLogger(ROOT).getEffectiveLevel() > logging.INFO


configure()  # imported: the default until a command sets its own
