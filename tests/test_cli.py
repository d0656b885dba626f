"""CLI smoke and behaviour tests: every command answers --help; prompt/presets/demo do what they say."""

from __future__ import annotations

import subprocess
import sys

import pytest
import typer
from typer.testing import CliRunner

from unified_vla.cli.main import app
from unified_vla.embodiment import list_embodiments
from unified_vla.presets import preset_names

runner = CliRunner()


def _command_paths(command, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    paths = [prefix]
    if hasattr(command, "commands"):  # a group (typer vendors its own click classes)
        for name, sub in command.commands.items():
            paths += _command_paths(sub, (*prefix, name))
    return paths


COMMANDS = _command_paths(typer.main.get_command(app))


def test_the_documented_commands_exist():
    assert {("prompt", "render"), ("prompt", "new"), ("prompt", "validate"), ("prompt", "list"),
            ("presets",), ("presets", "show"), ("demo",)} <= set(COMMANDS)


@pytest.mark.parametrize("path", COMMANDS, ids=lambda p: " ".join(p) or "uvla")
def test_every_command_has_useful_help(path):
    result = runner.invoke(app, [*path, "--help"])
    assert result.exit_code == 0, result.output
    assert "Usage:" in result.output
    body = result.output.split("Usage:", 1)[1]
    assert len(body.strip().splitlines()) >= 3, "help must say more than the usage line"


def test_render_prints_exactly_the_sentence():
    result = runner.invoke(app, ["prompt", "render", "--embodiment", "widowx", "--instruction", "put the spoon on the towel"])
    assert result.exit_code == 0
    assert result.stdout == (
        "The robot is widowx with single arm. The control frequency is 5 Hz. Please predict the next 16 "
        "control actions to execute the following task: put the spoon on the towel.\n"
    )


def test_render_with_overrides():
    result = runner.invoke(app, ["prompt", "render", "-e", "aloha", "-i", "fold", "--fps", "25", "--chunk", "8"])
    assert result.exit_code == 0
    assert "The control frequency is 25 Hz. Please predict the next 8 control actions" in result.stdout


def test_unknown_embodiment_and_preset_suggest_close_names():
    result = runner.invoke(app, ["prompt", "render", "-e", "widowz", "-i", "x"])
    assert result.exit_code == 2
    assert "unknown embodiment" in result.stderr and "widowx" in result.stderr
    assert result.stdout == ""
    result = runner.invoke(app, ["presets", "show", "pi0-tyni"])
    assert result.exit_code == 2 and "pi0-tiny" in result.stderr


def test_prompt_list_shows_every_embodiment():
    result = runner.invoke(app, ["prompt", "list"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    for body in list_embodiments():
        assert body.name in result.stdout


def test_presets_list_and_show():
    result = runner.invoke(app, ["presets"], env={"COLUMNS": "250"})
    assert result.exit_code == 0
    for name in preset_names():
        assert name in result.stdout
    result = runner.invoke(app, ["presets", "show", "pi0-full"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    assert "gemma_expert" in result.stdout and "zscore" in result.stdout and "horizon: 50" in result.stdout


def test_new_robot_workflow(tmp_path, monkeypatch):
    """What the README tells a new user: new -> edit -> validate -> render."""
    monkeypatch.chdir(tmp_path)
    result = runner.invoke(app, ["prompt", "new", "myrobot"])
    assert result.exit_code == 0, result.output
    path = tmp_path / "prompts" / "myrobot.yaml"
    text = path.read_text()
    assert text.count("#") > 20, "the scaffold explains every field"
    # the user edits the file: a 20 Hz dual-arm robot with a waist
    text = text.replace("arms: single", "arms: dual").replace("waist: false", "waist: true")
    text = text.replace("control_frequency_hz: 10", "control_frequency_hz: 20")
    path.write_text(text)
    result = runner.invoke(app, ["prompt", "validate", str(path)])
    assert result.exit_code == 0 and "myrobot" in result.stdout
    result = runner.invoke(app, ["prompt", "render", "-e", "myrobot", "-i", "wave hello"])
    assert result.exit_code == 0, result.output
    assert result.stdout == (
        "The robot is myrobot with dual arms, waist. The control frequency is 20 Hz. Please predict the next 16 "
        "control actions to execute the following task: wave hello.\n"
    )
    # nothing that was saved is lost: a second `new` refuses to overwrite the edited file
    result = runner.invoke(app, ["prompt", "new", "myrobot"])
    assert result.exit_code == 2 and "--force" in result.stderr
    assert path.read_text() == text


def test_new_rejects_bad_names(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = runner.invoke(app, ["prompt", "new", "My-Robot"])
    assert result.exit_code == 2 and "'name'" in result.stderr
    assert not (tmp_path / "prompts").exists()


def test_validate_reports_each_bad_file(tmp_path):
    good = tmp_path / "good_bot.yaml"
    runner.invoke(app, ["prompt", "new", "good_bot", "--out", str(good)])
    bad = tmp_path / "bad_bot.yaml"
    bad.write_text(good.read_text().replace("name: good_bot", "name: bad_bot").replace("chunk_size: 16", "chunk_size: many"))
    result = runner.invoke(app, ["prompt", "validate", str(good), str(bad)])
    assert result.exit_code == 1
    assert "good_bot" in result.stdout
    assert str(bad) in result.stderr and "chunk_size" in result.stderr and "'many'" in result.stderr


def test_console_script_runs():
    result = subprocess.run([sys.executable, "-m", "unified_vla.cli.main", "--version"], capture_output=True, text=True)
    assert result.returncode == 0 and result.stdout.strip()
