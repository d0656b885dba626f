"""``--fresh`` deletes only what the command wrote: ``uvla demo --fresh`` and ``uvla compare --fresh`` used to delete
whatever ``--out`` held (a user's ``thesis/chapter1.txt`` went, issue 38).

Each command leaves its marker (``.uvla-demo``, ``.uvla-compare``) in its folder; ``--fresh`` on a folder holding
anything else refuses in one line naming the first foreign file, before any work, and deletes nothing. The recipes
are replaced by stand-ins that record the folder they were handed, so no test here trains or collects anything.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from unified_vla.cli import demo as demo_cli
from unified_vla.cli.main import app
from unified_vla.recipes.compare import runner as compare_runner

runner = CliRunner()
COMPARE = ["compare", "qwen-vla-tiny", "pi0-tiny", "--quick", "--seeds", "1", "--num-envs", "1"]


class Reached(Exception):
    """The command got past its checks to the work: the stand-in for the recipe stops it here."""


def _listing(root: Path) -> dict[str, str | None]:
    """Every path under ``root`` (links not followed) -> its text (None for folders and links)."""
    out = {}
    for path in sorted(root.rglob("*")):
        rel = str(path.relative_to(root))
        out[rel] = path.read_text() if path.is_file() and not path.is_symlink() else None
    return out


@pytest.fixture
def demo_work(monkeypatch):
    """Replace the demo's recipes with one that records what --out held when the work would start."""
    seen = []

    def record(budget, preset, out, num_envs=2, **options):
        seen.append(_listing(out))
        raise Reached()

    from unified_vla.recipes import results, results_rl

    monkeypatch.setattr(demo_cli, "run_recipe", record)
    monkeypatch.setattr(results, "run_results", record)
    monkeypatch.setattr(results_rl, "run_results_rl", record)
    return seen


@pytest.fixture
def compare_work(monkeypatch):
    """The real ``run_comparison`` up to its data: what OUT held when the data would be prepared is recorded."""
    seen = []

    def record(recipe, out, num_envs):
        seen.append(_listing(out))
        raise Reached()

    monkeypatch.setattr(compare_runner, "prepare_shared_data", record)
    return seen


def _demo(out: Path, *extra: str):
    return runner.invoke(app, ["demo", "--quick", *extra, "--out", str(out)])


def _compare(out: Path, *extra: str):
    return runner.invoke(app, [*COMPARE, *extra, "--out", str(out)])


def _one_error_line(result) -> str:
    assert result.exit_code == 2, (result.output, result.exception)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), result.stderr
    return lines[0]


def _own_demo_folder(out: Path) -> None:
    """What a quick demo leaves (top level as run_recipe writes it), beside its marker."""
    for rel in ("runs/data/mobile_nav/meta/info.json", "t2a/checkpoints/step_00000006/meta.json",
                "cpt/metrics.jsonl", "sft/checkpoints/step_00000006/eval/x.json", "summary.json", "losses.png"):
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_text("written by uvla demo")


def _own_compare_folder(out: Path) -> None:
    for rel in ("data/mobilenav/meta/info.json", "runs/pi0-tiny/seed0/cpt/metrics.jsonl", "runs/pi0-tiny/seed0/cpt.done.json",
                "evals/pi0-tiny/seed0/MobileNav-train.json", "latency/sizes.json",
                "results.json", "report.md", "losses.png", "success.png", "latency.png"):
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_text("written by uvla compare")


# ---------------------------------------------------------------- a user's files are never deleted

# case -> the user's file, under out; {folder}: a name the command writes as a folder (not made by _own_*_folder)
USER_FOLDERS = {
    "a folder of the user's": "chapter1.txt",
    "the user's file in a subfolder": "thesis/chapter1.txt",
    "a file named like one of the command's folders": "{folder}",
}
FOLDER_NAME = {"demo": "eval", "compare": "logs"}


def _user_file(out: Path, case: str, command: str) -> Path:
    path = out / USER_FOLDERS[case].format(folder=FOLDER_NAME[command])
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("my thesis")
    return path


@pytest.mark.parametrize("marked", [False, True], ids=["no marker", "the command's marker"])
@pytest.mark.parametrize("case", list(USER_FOLDERS))
def test_demo_fresh_refuses_a_folder_holding_a_users_file_and_keeps_it(tmp_path, demo_work, case, marked):
    out = tmp_path / "thesis-folder"
    out.mkdir()
    if marked:  # a demo ran here once, then the user put their file beside its outputs
        _demo(out)
        _own_demo_folder(out)
    named = _user_file(out, case, "demo")
    before = _listing(out)
    demo_work.clear()
    line = _one_error_line(_demo(out, "--fresh"))
    assert str(named) in line and "--fresh" in line and "deletes nothing" in line
    assert _listing(out) == before  # nothing deleted, nothing written
    assert demo_work == []  # refused before any work


@pytest.mark.parametrize("marked", [False, True], ids=["no marker", "the command's marker"])
@pytest.mark.parametrize("case", list(USER_FOLDERS))
def test_compare_fresh_refuses_a_folder_holding_a_users_file_and_keeps_it(tmp_path, compare_work, case, marked):
    out = tmp_path / "thesis-folder"
    out.mkdir()
    if marked:
        _compare(out)
        _own_compare_folder(out)
    named = _user_file(out, case, "compare")
    before = _listing(out)
    compare_work.clear()
    line = _one_error_line(_compare(out, "--fresh"))
    assert str(named) in line and "deletes nothing" in line
    assert _listing(out) == before
    assert compare_work == []


@pytest.mark.parametrize("command", ["demo", "compare"])
def test_a_link_in_the_folder_is_foreign_and_what_it_points_to_is_kept(tmp_path, demo_work, compare_work, command):
    mine = tmp_path / "my-data"
    mine.mkdir()
    (mine / "precious.txt").write_text("mine")
    out = tmp_path / "out"
    out.mkdir()
    (out / "data").symlink_to(mine, target_is_directory=True)  # a name the command writes, as a link
    run = _demo if command == "demo" else _compare
    line = _one_error_line(run(out, "--fresh"))
    assert str(out / "data") in line
    assert (out / "data").is_symlink() and (mine / "precious.txt").read_text() == "mine"


def test_a_folder_of_the_other_command_is_foreign(tmp_path, demo_work, compare_work):
    """A comparison folder is not the demo's to clear (nor the other way round)."""
    compare_folder, demo_folder = tmp_path / "c", tmp_path / "d"
    _compare(compare_folder)
    assert _one_error_line(_demo(compare_folder, "--fresh")).count(str(compare_folder / ".uvla-compare")) == 1
    _demo(demo_folder)
    _own_demo_folder(demo_folder)
    assert str(demo_folder / ".uvla-demo") in _one_error_line(_compare(demo_folder, "--fresh"))
    assert (compare_folder / "comparison.json").exists() and (demo_folder / "summary.json").exists()


@pytest.mark.parametrize("command", ["demo", "compare"])
def test_an_old_folder_without_the_marker_is_refused_with_what_to_do(tmp_path, demo_work, compare_work, command):
    """Written before the marker existed: the command's layout, but nothing proves it is the command's; the user is
    told to delete it by hand."""
    out = tmp_path / "old"
    out.mkdir()
    (_own_demo_folder if command == "demo" else _own_compare_folder)(out)
    before = _listing(out)
    line = _one_error_line((_demo if command == "demo" else _compare)(out, "--fresh"))
    assert f"holds no .uvla-{command} mark" in line and "delete it yourself" in line
    assert _listing(out) == before


def test_compare_checks_every_argument_before_fresh_deletes_anything(tmp_path, compare_work):
    """A command refused for another argument leaves its own folder as it was, too."""
    out = tmp_path / "c"
    _compare(out)
    _own_compare_folder(out)
    before = _listing(out)
    line = _one_error_line(_compare(out, "--fresh", "--jobs", "0"))
    assert "--jobs" in line and _listing(out) == before


def test_an_out_that_is_a_file_is_refused_in_one_line(tmp_path, demo_work, compare_work):
    path = tmp_path / "notes.txt"
    path.write_text("mine")
    for run in (_demo, _compare):
        for extra in ((), ("--fresh",)):
            line = _one_error_line(run(path, *extra))
            assert str(path) in line and "is a file" in line
    assert path.read_text() == "mine"


# ---------------------------------------------------------------- the command's own folder is cleared as before


def test_demo_marks_its_folder_and_fresh_clears_it_to_start_over(tmp_path, demo_work):
    """``make demo-quick`` (``uvla demo --quick --fresh --out runs/demo-quick``): on a fresh checkout, and again."""
    out = tmp_path / "runs" / "demo-quick"
    assert isinstance(_demo(out, "--fresh").exception, Reached)  # no folder yet: nothing to clear
    assert list(demo_work[-1]) == [".uvla-demo"]  # marked before any work
    assert json.loads((out / ".uvla-demo").read_text())["kind"] == "demo"
    _own_demo_folder(out)
    (out / ".uvla-demo.12345.tmp").write_text("{}")  # an interrupted marker write is the command's own too
    assert isinstance(_demo(out, "--fresh").exception, Reached)
    assert list(demo_work[-1]) == [".uvla-demo"]  # its outputs gone, the marker kept
    _own_demo_folder(out)
    assert isinstance(_demo(out).exception, Reached)  # without --fresh everything is kept (a re-run continues)
    assert "summary.json" in demo_work[-1] and "t2a/checkpoints/step_00000006/meta.json" in demo_work[-1]


def test_demo_fresh_accepts_the_results_budgets_layouts(tmp_path, demo_work):
    """What --results and --results-rl write at the top level is the demo's own as well."""
    out = tmp_path / "results"
    _demo(out)
    for rel in ("data/mobilenav/meta/info.json", "mobilenav_start.yaml", "tabletoppickplace.yaml",
                "start-mobilenav/metrics.jsonl", "sft-tabletoppickplace.log", "start/metrics.jsonl", "sft.log",
                "eval/sft.json", "rl-seed0/evaluations.json", "rl-seed2.log", "sb3-progress0.5/results.json",
                "rl_curve.png", "summary.json", "control/metrics.jsonl", "control.log", "eval/control.json",
                "mobilenav/rl-seed0/config.yaml", "tabletoppickplace/control/config.yaml"):
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_text("written by uvla demo")
    assert isinstance(runner.invoke(app, ["demo", "--results-rl", "--fresh", "--out", str(out)]).exception, Reached)
    assert list(demo_work[-1]) == [".uvla-demo"]


def test_compare_marks_its_folder_and_fresh_clears_it_to_start_over(tmp_path, compare_work):
    out = tmp_path / "compare"
    assert isinstance(_compare(out).exception, Reached)
    assert set(compare_work[-1]) == {".uvla-compare", "comparison.json"}  # the mark, then the fingerprint
    assert json.loads((out / ".uvla-compare").read_text())["kind"] == "compare"
    _own_compare_folder(out)
    (out / f".results.json.{os.getpid()}.tmp").write_text("{")  # a write_json killed midway
    assert isinstance(_compare(out, "--fresh").exception, Reached)
    assert set(compare_work[-1]) == {".uvla-compare", "comparison.json"}  # cleared, then started over
