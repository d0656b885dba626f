"""Issue 38 (round 2), data items: concurrent writers of one dataset, and datasets that must never reach the hub.

* Two ``uvla collect`` into one folder both exited 0: two ``--append`` left 64 episodes of 68, two fresh
  collections of different envs kept only the second. The dataset folder is now locked for the whole write
  (staging copy and swap included); the second writer is refused in one line naming the folder and the holder.
* A local dataset missing ``meta/tasks.parquet``, ``meta/episodes/`` or ``data/`` made LeRobot ask the Hugging
  Face Hub for ``uvla/<folder>`` and fail with a connection error. Now a missing file is one line naming it, and
  no reader can reach the hub.
* A malformed ``meta/info.json`` (and a bad ``data stats --json`` target) is one line naming the file and field.

Every test here failed on the code before the fix.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from unified_vla.cli.main import app
from unified_vla.errors import ConfigError

runner = CliRunner()


def _error_line(result) -> str:
    """The CLI's error: exactly one ``error:`` line on stderr, no traceback (progress bars may print too)."""
    assert "Traceback" not in result.output, result.output
    lines = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, result.stderr
    return lines[0]


def _episodes(root: Path) -> tuple[int, list[int], str]:
    """(episodes in the parquet data, the recorded seeds, the env) of a collected dataset, read without LeRobot."""
    import pyarrow.parquet as pq

    indices = set()
    for path in root.glob("data/*/*.parquet"):
        indices.update(pq.read_table(path, columns=["episode_index"]).column("episode_index").to_pylist())
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["total_episodes"] == len(indices)
    return len(indices), info["uvla_episode_seeds"], info["uvla_env"]


# ---- item 3: one writer per dataset folder ------------------------------------------------------------------------

# A real `collect --append` in its own process, stopped right before it swaps its finished copy in: the moment
# the old code let a second writer copy the same dataset, append to it, and have one of the two results lost.
_PAUSED_APPEND = """
import sys
import unified_vla.data.collect as collect_module
swap = collect_module._swap_in
def paused(staging, target):
    print("swapping", flush=True)
    sys.stdin.readline()
    swap(staging, target)
collect_module._swap_in = paused
collect_module.collect("uvla/MobileNav-v0", 2, sys.argv[1], append=True)
print("done", flush=True)
"""


def test_a_second_append_while_one_runs_is_refused_and_the_first_keeps_every_episode(tmp_path):
    from unified_vla.data.collect import collect

    root = tmp_path / "nav"
    collect("uvla/MobileNav-v0", 2, root)
    first = subprocess.Popen([sys.executable, "-c", _PAUSED_APPEND, str(root)], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert first.stdout.readline().strip() == "swapping", first.stderr.read()
        second = runner.invoke(app, ["collect", "--env", "uvla/MobileNav-v0", "-n", "2", "--out", str(root), "--append"])
        assert second.exit_code == 2, second.output
        line = _error_line(second)
        assert str(root) in line and f"PID {first.pid} on host {socket.gethostname()}" in line
        first.stdin.write("\n")
        first.stdin.flush()
        out, err = first.communicate(timeout=120)
        assert first.returncode == 0 and "done" in out, err
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert _episodes(root) == (4, [0, 1, 2, 3], "uvla/MobileNav-v0")  # the first writer's two episodes, all there
    assert not list(tmp_path.glob(".nav.uvla-*")), "no copy left beside it"


def test_a_fresh_collect_of_another_env_into_a_folder_being_written_is_refused(tmp_path, monkeypatch):
    """Two fresh collections of different envs into one --out: the second is refused while the first swaps its
    finished dataset in (the lock spans the whole write), and the first's dataset is the one that remains."""
    import unified_vla.data.collect as collect_module

    root = tmp_path / "mixed"
    refused: list[ConfigError] = []
    swap = collect_module._swap_in

    def second_writer_meanwhile(staging, target):
        try:  # another writer, on another open file of the lock (what a second process has)
            collect_module.collect("uvla/TabletopPickPlace-v0", 1, root)
        except ConfigError as err:
            refused.append(err)
        swap(staging, target)

    monkeypatch.setattr(collect_module, "_swap_in", second_writer_meanwhile)
    summary = collect_module.collect("uvla/MobileNav-v0", 2, root)
    assert summary.episodes_written == 2
    assert len(refused) == 1, "the second writer was refused"
    message = str(refused[0])
    assert refused[0].field == "--out" and str(root) in message and f"PID {os.getpid()}" in message
    assert "\n" not in message
    assert _episodes(root) == (2, [0, 1], "uvla/MobileNav-v0")


_HOLD_DATASET_LOCK = """
import sys, time
from unified_vla.data.writer import dataset_write_lock
with dataset_write_lock(sys.argv[1]):
    print("locked", flush=True)
    time.sleep(120)
"""


def test_a_killed_writer_leaves_no_stale_lock(tmp_path):
    from unified_vla.data.collect import collect

    root = tmp_path / "nav"
    holder = subprocess.Popen([sys.executable, "-c", _HOLD_DATASET_LOCK, str(root)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked", holder.stderr.read()
        refused = runner.invoke(app, ["collect", "--env", "uvla/MobileNav-v0", "-n", "1", "--out", str(root)])
        assert refused.exit_code == 2 and f"PID {holder.pid}" in _error_line(refused)
        assert not root.exists() and not list(tmp_path.glob(".nav.uvla-*")), "refused before writing anything"
    finally:
        holder.kill()  # SIGKILL: no cleanup runs; the kernel drops the lock
        holder.wait()
    assert collect("uvla/MobileNav-v0", 1, root).episodes_written == 1


def test_forked_children_do_not_keep_the_dataset_lock(tmp_path):
    """An env subprocess forked by a collection must not hold the dataset's lock after the collection ends."""
    import time

    from unified_vla.data.writer import dataset_write_lock

    root = tmp_path / "ds"
    with dataset_write_lock(root):
        pid = os.fork()
        if pid == 0:  # the child outlives the parent's hold
            time.sleep(3)
            os._exit(0)
    try:
        take = "import sys; from unified_vla.data.writer import dataset_write_lock; dataset_write_lock(sys.argv[1]).__enter__()"
        child = subprocess.run([sys.executable, "-c", take, str(root)], capture_output=True, text=True, check=False)
        assert child.returncode == 0, child.stderr
    finally:
        os.waitpid(pid, 0)


def test_write_lerobot_dataset_refuses_a_folder_another_writer_holds(tmp_path):
    from unified_vla.data.fake import write_fake_dataset
    from unified_vla.data.writer import dataset_write_lock

    root = tmp_path / "arm"
    with dataset_write_lock(root), pytest.raises(ConfigError, match="in use by PID"):
        write_fake_dataset(root, "widowx", [3], image_size=8)
    assert not root.exists()
    write_fake_dataset(root, "widowx", [3], image_size=8)  # released


# ---- item 6: local datasets never reach the Hugging Face Hub -----------------------------------------------------

@pytest.fixture
def no_network(monkeypatch):
    """Any socket connection fails, and every way LeRobot reaches the hub is recorded (and fails)."""
    import huggingface_hub
    import lerobot.datasets.lerobot_dataset as lerobot_dataset

    calls: list[str] = []

    def refuse(*args, **kwargs):
        raise OSError("the network is blocked in this test")

    def recorded(name):
        def call(*args, **kwargs):
            calls.append(name)
            raise OSError(f"{name}: the network is blocked in this test")
        return call

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(huggingface_hub.HfApi, "list_repo_refs", recorded("list_repo_refs"))
    monkeypatch.setattr(lerobot_dataset, "snapshot_download", recorded("snapshot_download"))
    return calls


@pytest.fixture
def mixture(tmp_path):
    from unified_vla.data.fake import write_fake_dataset

    root = write_fake_dataset(tmp_path / "arm", "widowx", [5, 6], image_size=8)
    path = tmp_path / "mini.yaml"
    path.write_text(f"name: mini\ndescription: x\ndatasets:\n  - {{path: {root}, weight: 1, stages: [cpt]}}\n")
    return path, root


def _remove(path: Path) -> None:
    import shutil

    shutil.rmtree(path) if path.is_dir() else path.unlink()


@pytest.mark.parametrize("missing", ["meta/tasks.parquet", "meta/episodes", "data"])
@pytest.mark.parametrize("command", ["stats", "show"])
def test_a_missing_file_is_one_line_naming_it_and_never_calls_the_hub(mixture, no_network, missing, command):
    path, root = mixture
    _remove(root / missing)
    result = runner.invoke(app, ["data", command, str(path)])
    assert result.exit_code == 2, result.output
    line = _error_line(result)
    assert str(root / missing) in line and "datasets[0].path" in line
    assert no_network == [], "the hub was called"
    assert not (root / missing).exists(), "nothing was fetched or created in its place"


@pytest.mark.parametrize("missing", ["meta/tasks.parquet", "meta/episodes", "data"])
def test_lerobot_source_names_the_missing_file_without_the_hub(mixture, no_network, missing):
    from unified_vla.data.dataset import LeRobotSource

    _, root = mixture
    _remove(root / missing)
    with pytest.raises(ConfigError) as err:
        LeRobotSource(root, with_images=False)
    assert str(root / missing) in str(err.value) and "\n" not in str(err.value)
    assert no_network == []


def test_episodes_missing_from_the_data_files_never_reach_the_hub(mixture, no_network):
    """Every file there, but the data holds fewer episodes than meta/ records: LeRobot's cue to download."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    path, root = mixture
    data_file = next(root.glob("data/*/*.parquet"))
    table = pq.read_table(data_file)
    pq.write_table(table.filter(pc.equal(table.column("episode_index"), 0)), data_file)
    result = runner.invoke(app, ["data", "stats", str(path)])
    assert result.exit_code == 2, result.output
    line = _error_line(result)
    assert str(root) in line and "episode" in line
    assert no_network == []


def test_collect_append_onto_an_incomplete_dataset_never_reaches_the_hub(tmp_path, no_network):
    from unified_vla.data.collect import collect

    root = tmp_path / "nav"
    collect("uvla/MobileNav-v0", 1, root)
    (root / "meta" / "tasks.parquet").unlink()
    with pytest.raises(ConfigError) as err:
        collect("uvla/MobileNav-v0", 1, root, append=True)
    assert "tasks.parquet" in str(err.value)
    assert no_network == [] and not list(tmp_path.glob(".nav.uvla-*"))


# ---- then: a malformed meta/info.json, a bad --json target ----------------------------------------------------------

def _edit_features(key, value):
    def edit(info):
        if value is None:
            del info["features"][key]["shape"]
        else:
            info["features"][key] = value
        return json.dumps(info)
    return edit


def _set(key, value):
    def edit(info):
        info[key] = value
        return json.dumps(info)  # float("inf") is written as Infinity, as a hand-edited file may hold it
    return edit


INFO_EDITS = {
    "not JSON": (lambda info: "{not json", "meta/info.json", "JSON"),
    "a list": (lambda info: "[]", "meta/info.json", "JSON object"),
    "a feature without shape": (_edit_features("action", None), "features.action.shape", "shape"),
    "an image feature as a string": (_edit_features("observation.images.cam_wrist", "image"),
                                     "features.observation.images.cam_wrist", "dtype"),
    "codebase v2.1": (_set("codebase_version", "v2.1"), "codebase_version", "v3"),
    "fps Infinity": (_set("fps", float("inf")), "fps", "inf"),
    "fps 1e300": (_set("fps", 1e300), "fps", "1e+300"),
    "no episode but frames": (_set("total_episodes", 0), "total_episodes", "total_frames"),
}


@pytest.mark.parametrize("case", list(INFO_EDITS))
@pytest.mark.parametrize("command", ["stats", "check"])
def test_a_malformed_info_json_is_one_line_naming_the_file_and_field(mixture, no_network, case, command):
    path, root = mixture
    edit, field, words = INFO_EDITS[case]
    info_path = root / "meta" / "info.json"
    info_path.write_text(edit(json.loads(info_path.read_text())))
    result = runner.invoke(app, ["data", command, str(path)], env={"COLUMNS": "400"})
    assert result.exit_code == 2, result.output
    line = _error_line(result)
    assert str(info_path) in line and field in line and words in line, line
    assert no_network == []


def test_data_stats_json_into_a_missing_folder_or_onto_a_folder_is_one_line(mixture, tmp_path):
    path, _ = mixture
    for target in (tmp_path / "missing" / "dir" / "x.json", tmp_path):
        result = runner.invoke(app, ["data", "stats", str(path), "--json", str(target)])
        assert result.exit_code == 2, result.output
        line = _error_line(result)
        assert "--json" in line and str(target) in line
    assert not (tmp_path / "missing").exists()


def test_a_good_dataset_still_reads_with_the_network_blocked(mixture, no_network, tmp_path):
    path, _ = mixture
    result = runner.invoke(app, ["data", "stats", str(path), "--json", str(tmp_path / "s.json")])
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "s.json").read_text())["rows"][0]["episodes"] == 2
    assert no_network == []


def test_the_hub_guard_is_undone_after_opening(mixture):
    """Opening a dataset patches LeRobot's hub entry points only while LeRobot reads it."""
    import lerobot.datasets.lerobot_dataset as lerobot_dataset

    from unified_vla.data.dataset import LeRobotSource

    before = (lerobot_dataset.get_safe_version, lerobot_dataset.snapshot_download)
    LeRobotSource(mixture[1], with_images=False)
    assert (lerobot_dataset.get_safe_version, lerobot_dataset.snapshot_download) == before

