"""The README's usage names every option each command takes, its table every exit code, and
completion works as it says."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from mobets.cli import VERBOSITY, cli
from mobets.exits import Exit

README = Path(__file__).resolve().parents[1] / "README.md"


def _usage_lines(command: str) -> str:
    block = re.search(r"## Usage\n\n```sh\n(.*?)```", README.read_text(), re.S).group(1)
    joined = block.replace("\\\n", " ")
    return " ".join(line for line in joined.splitlines() if line.startswith(f"mobets {command} "))


@pytest.mark.parametrize("command", sorted(cli.commands))
def test_the_usage_names_every_option(command):
    usage = _usage_lines(command)
    assert usage, f"README's usage has no line for mobets {command}"
    shared = {o for p in VERBOSITY for o in p.opts}  # on every command: the README says so once
    options = [o for p in cli.commands[command].params for o in p.opts  # hidden: plumbing between mobets' processes
               if o.startswith("--") and o != "--help" and o not in shared and not getattr(p, "hidden", False)]
    missing = [o for o in options if not re.search(re.escape(o) + r"\b", usage)]
    assert not missing, f"mobets {command}: the README's usage leaves out {missing}"


def test_the_exit_code_table_has_every_code_and_no_other():
    codes = {int(c) for c in re.findall(r"^\| (\d+) \| ", README.read_text(), re.M)}
    assert codes == {int(e) for e in Exit}


def test_bash_completion_as_the_readme_says():
    assert "_MOBETS_COMPLETE=bash_source mobets" in README.read_text()
    mobets = Path(sys.executable).with_name("mobets")
    script = subprocess.run([str(mobets)], env={**os.environ, "_MOBETS_COMPLETE": "bash_source"},
                            capture_output=True, text=True, timeout=60).stdout
    assert "complete -o nosort -F" in script and "_mobets_completion" in script
    # and the script's callback completes a command's options
    done = subprocess.run([str(mobets)], env={**os.environ, "_MOBETS_COMPLETE": "bash_complete",
                                                "COMP_WORDS": "mobets run --lock", "COMP_CWORD": "2"},
                          capture_output=True, text=True, timeout=60).stdout
    assert "--lockstep" in done, done


def test_the_readme_says_once_that_every_command_takes_the_verbosity():
    assert "Every command also takes `-v`/`--verbose` and `-q`/`--quiet`" in README.read_text()
