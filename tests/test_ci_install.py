"""CI runs the README's install, not a copy of it.

A green CI once hid that `make test` failed on a fresh machine: `.ci/run` installed the FFmpeg
libraries itself, the README's `make` targets did not. These tests keep the two from drifting:
`.ci/run` only calls `make` targets, every one of them sets up through `make setup`, and the system
packages the library's own error messages tell a user to install are the ones `make setup` installs.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
INSTALLERS = ("apt-get", "apt", "dpkg", "pip", "pip3", "uv", "conda", "curl", "wget", "brew", "python", "python3")


def _ci_commands() -> list[list[str]]:
    commands = []
    for line in (ROOT / ".ci" / "run").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if not line or line.startswith(("set ", "cd ")):
            continue
        for part in re.split(r"&&|\|\||;|\|", line):
            if part.strip():
                commands.append(shlex.split(part))
    return commands


def _make_prerequisites() -> dict[str, list[str]]:
    rules = {}
    for line in (ROOT / "Makefile").read_text().splitlines():
        match = re.match(r"^([a-z][a-z-]*):(?!=)([^#]*)", line)
        if match:
            rules[match.group(1)] = match.group(2).split()
    return rules


def _makefile_variable(name: str) -> list[str]:
    text = (ROOT / "Makefile").read_text()
    match = re.search(rf"^{name} :=(.*)$", text, flags=re.MULTILINE)
    assert match, f"Makefile defines no {name}"
    return match.group(1).split()


def test_ci_run_installs_nothing_itself():
    commands = _ci_commands()
    assert commands, ".ci/run runs no command"
    for argv in commands:
        assert argv[0] not in INSTALLERS, f".ci/run runs {' '.join(argv)!r}: install it from a make target instead"
        assert argv[0] == "make", f".ci/run runs {' '.join(argv)!r}; it may only call the README's make targets"


def test_every_ci_target_sets_up_first():
    rules = _make_prerequisites()
    for argv in _ci_commands():
        for target in argv[1:]:
            assert target in rules, f".ci/run calls 'make {target}', which the Makefile does not define"
            assert "setup" in rules[target], f"'make {target}' does not depend on setup: a fresh machine lacks the install"
    assert "setup-system" in rules["setup"], "make setup does not install the system libraries"


def test_the_libraries_the_error_messages_name_are_the_ones_setup_installs():
    from unified_vla.data.dataset import FFMPEG_PACKAGES

    assert FFMPEG_PACKAGES.split() == _makefile_variable("FFMPEG_PACKAGES")
    system = _makefile_variable("SYSTEM_PACKAGES")
    assert "$(FFMPEG_PACKAGES)" in system and "$(GL_PACKAGES)" in system
