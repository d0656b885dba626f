"""What a new robot's user is told before training (issue 36, items 3 and 4): a declared ``range`` the data
leave, a shipped warm-up longer than a short run, the normalisation stats ``data stats`` prints, a scaffold
that shows ``range:``, ``--branch`` only where it means something, and a README that says what the code does.
(The chunk-vs-horizon notes of ``prompt validate``, ``prompt render``, ``data check`` and ``uvla stage`` are
tested on a new robot in tests/test_own_robot_serving.py.)"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import pytest
import yaml
from test_own_robot import _cwd, runner

from unified_vla.cli.main import app
from unified_vla.errors import ConfigError

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture
def widowx_data(tmp_path) -> Path:
    """A small widowx dataset, a mixture over it and an own copy of the widowx prompt in ./prompts."""
    from unified_vla.data.fake import write_fake_dataset

    write_fake_dataset(tmp_path / "arm", "widowx", [6, 5], image_size=8)
    (tmp_path / "m.yaml").write_text("name: m\ndescription: widowx\ndatasets:\n"
                                     "  - {path: arm, weight: 1.0, stages: [sft]}\n")
    (tmp_path / "prompts").mkdir()
    shipped = Path(__file__).resolve().parents[1] / "prompts" / "widowx.yaml"
    (tmp_path / "prompts" / "widowx.yaml").write_text(shipped.read_text())
    return tmp_path


def _set_range(root: Path, channel: str, bounds) -> None:
    path = root / "prompts" / "widowx.yaml"
    body = yaml.safe_load(path.read_text())
    body["action_channels"] = [{**c, "range": list(bounds)} if c["name"] == channel else c
                               for c in body["action_channels"]]
    path.write_text(yaml.safe_dump(body, sort_keys=False))


def test_data_check_warns_when_the_data_leave_a_declared_range(widowx_data):
    """Before: a gripper declared [0, 1] but recorded 0..100 passed the check; every served gripper action was then
    clipped to 1 without a word."""
    _set_range(widowx_data, "dx", (100.0, 101.0))  # far from the fake data
    _set_range(widowx_data, "gripper", (-1e6, 1e6))  # holds its data: no warning
    with _cwd(widowx_data):
        result = runner.invoke(app, ["data", "check", "m.yaml"])
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    assert re.search(r"action channel 'dx': its data \(q01\.\.q99 = \[[^\]]+\] m\) lie outside its declared "
                     r"range \[100, 101\] in \S*widowx\.yaml", text), text
    assert "a policy's outputs are clipped to that range" in text
    assert "'gripper'" not in text


def test_data_check_says_nothing_of_ranges_that_hold_the_data(widowx_data):
    with _cwd(widowx_data):
        result = runner.invoke(app, ["data", "check", "m.yaml"])
    assert result.exit_code == 0 and "declared range" not in result.output


def test_data_stats_prints_the_normalisation_stats_without_json(widowx_data):
    with _cwd(widowx_data):
        result = runner.invoke(app, ["data", "stats", "m.yaml"])
    assert result.exit_code == 0, result.output
    assert "normalisation stats of arm" in result.output and "q01" in result.output and "q99" in result.output
    rows = [line for line in result.output.splitlines() if line.count("│") >= 8]
    channels = {line.split("│")[2].strip() for line in rows}
    assert {"dx", "dyaw", "gripper", "x", "z"} <= channels  # widowx's action channels, and its state ones


def test_a_short_run_clamps_the_shipped_warmup_with_one_note(caplog):
    """Before: ``--set steps=5`` failed on the shipped ``warmup_steps: 20``."""
    from unified_vla.training.config import shipped_stage_config

    with caplog.at_level(logging.INFO, logger="uvla.progress"):
        config = shipped_stage_config("t2a", "qwen-vla-tiny", {"steps": 5})
    assert (config.steps, config.warmup_steps) == (5, 5)
    notes = [r.getMessage() for r in caplog.records if "warmup" in r.getMessage()]
    assert notes == [("warmup_steps 20 is more than steps 5: the warm-up is clamped to 5 steps "
                      "(set warmup_steps to choose another)")]
    with pytest.raises(ConfigError) as err:  # asked for explicitly: still refused
        shipped_stage_config("t2a", "qwen-vla-tiny", {"steps": 5, "warmup_steps": 20})
    assert err.value.field == "warmup_steps"


def test_branch_is_an_option_of_sft_only():
    for stage in ("t2a", "cpt"):
        result = runner.invoke(app, ["stage", stage, "--help"], env={"COLUMNS": "200"})
        assert result.exit_code == 0 and "--branch" not in result.output and "--mixture" in result.output
    assert "--branch" in runner.invoke(app, ["stage", "sft", "--help"], env={"COLUMNS": "200"}).output


def test_the_scaffold_shows_a_range_that_validates_once_uncommented():
    from unified_vla.cli.prompt import scaffold
    from unified_vla.embodiment import Embodiment

    text = scaffold("myrobot")
    example = next((line for line in text.splitlines() if re.match(r"\s*#\s*- \{name: .*range: \[", line)), None)
    assert example is not None, "no commented range: example"
    channel = yaml.safe_load(example.split("#", 1)[1])[0]
    data = yaml.safe_load(text)
    data["action_channels"] = [channel if c["name"] == channel["name"] else c for c in data["action_channels"]]
    body = Embodiment.model_validate(data)
    assert [c.range for c in body.action_channels if c.name == channel["name"]] == [(0.0, 1.0)]


def _section(title: str) -> str:
    text = README.read_text()
    start = text.index(f"## {title}")
    return text[start:text.index("\n## ", start + 1)]


def test_the_readme_says_what_the_code_does():
    robot = _section("How to add a robot")
    assert 'Policy.from_checkpoint("runs/myrobot/sft", clip="none")' in robot
    assert not any("predict(" in line and "clip=" in line for line in robot.splitlines())
    assert 'clip="none" to turn off' not in robot  # it was written beside the predict call
    assert "--set steps=5" in robot  # the quick example trains in seconds
    assert "uvla data stats" in robot and "normalisation stats" in robot
