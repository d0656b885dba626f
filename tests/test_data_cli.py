"""``uvla data ...``: the table, decoded samples, generators and clean errors (exit 2)."""

from __future__ import annotations

import json
import re
import textwrap

import pytest
from typer.testing import CliRunner

from unified_vla.cli.main import app

runner = CliRunner()


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    from unified_vla.data.fake import write_fake_dataset

    root = tmp_path_factory.mktemp("cli")
    write_fake_dataset(root / "arm", "widowx", [5, 6], image_size=8)
    write_fake_dataset(root / "nav", "ground_robot", [7], image_size=8)
    (root / "mini.yaml").write_text(textwrap.dedent("""\
        name: mini
        groups: {manipulation: 0.75, navigation: 0.25}
        datasets:
          - {path: arm, weight: n^alpha, group: manipulation, stages: [cpt]}
          - {path: nav, weight: 1, group: navigation, stages: [cpt]}
        """))
    return root


def run(*args):
    return runner.invoke(app, ["data", *map(str, args)], env={"COLUMNS": "200"})


def test_stats_prints_the_table(data_root, tmp_path):
    result = run("stats", data_root / "mini.yaml", "--data-root", data_root, "--json", tmp_path / "s.json")
    assert result.exit_code == 0, result.output
    lines = {line.split("│")[1].strip(): line for line in result.output.splitlines() if line.count("│") > 5}
    assert re.search(r"widowx .* 11 .* 2 .* n\^0\.43 .* 75\.00%", lines["arm"])
    assert re.search(r"ground_robot .* 7 .* 1 .* 1 .* 25\.00%", lines["nav"])
    assert "manipulation 75.00% (file: 75.0%)" in result.output
    import json

    saved = json.loads((tmp_path / "s.json").read_text())
    assert set(saved["stats"]) == {"arm", "nav"} and saved["stats"]["arm"]["action"]["count"] == 11


def test_show_decodes_samples(data_root):
    result = run("show", data_root / "mini.yaml", "--data-root", data_root, "--n", "4")
    assert result.exit_code == 0, result.output
    assert result.output.count("draw ") == 4
    assert "prompt: The robot is" in result.output
    assert re.search(r"mask: \d+/16 steps x (7|3) channels valid", result.output)


def test_check_prints_declared_group_shares():
    result = run("check", "cpt")
    assert result.exit_code == 0, result.output
    assert "manipulation 74.0%" in result.output


def test_unknown_dataset_path_is_a_clean_error(data_root, tmp_path):
    result = run("stats", data_root / "mini.yaml", "--data-root", tmp_path)
    assert result.exit_code == 2
    assert "error:" in result.output and "datasets[0].path" in result.output and "'arm'" in result.output
    assert "Traceback" not in result.output


def test_generators_write_datasets(tmp_path):
    result = run("vl", "--out", tmp_path / "vl", "--samples", "8", "--image-size", "16")
    assert result.exit_code == 0, result.output
    assert (tmp_path / "vl" / "uvla_vl.json").is_file()
    result = run("hands", "--out", tmp_path / "hands", "--episodes", "1", "--image-size", "16")
    assert result.exit_code == 0, result.output
    assert "synthetic" in result.output and (tmp_path / "hands" / "meta" / "eigengrasp_pca.safetensors").is_file()
    again = run("vl", "--out", tmp_path / "vl")
    assert again.exit_code == 2 and "exists" in again.output


def test_prepare_creates_what_is_missing_and_keeps_what_exists(tmp_path):
    (tmp_path / "p.yaml").write_text(textwrap.dedent("""\
        name: p
        datasets:
          - {path: data/nav, create: {env: uvla/MobileNav-v0}, weight: n^alpha, stages: [cpt]}
          - {path: data/hands, create: {generator: human_hands}, weight: n^alpha, stages: [cpt]}
          - {path: data/vl, create: {generator: vl}, loss: vl, weight: n^alpha, stages: [cpt]}
        """))
    args = ("prepare", tmp_path / "p.yaml", "--data-root", tmp_path, "--episodes", "1", "--hands-episodes", "1",
            "--vl-samples", "6", "--resolution", "64")
    first = run(*args)
    assert first.exit_code == 0, first.output
    assert first.output.count("created:") == 3
    second = run(*args)
    assert second.exit_code == 0 and second.output.count("exists (kept)") == 3
    stats = run("stats", tmp_path / "p.yaml", "--data-root", tmp_path)
    assert stats.exit_code == 0, stats.output
    assert "sim_base" in stats.output and "hands (synthetic)" in stats.output

    # Interrupted creations (each creator's last mark removed) are refused, then redone on request.
    for info_path, key in ((tmp_path / "data/nav/meta/info.json", "uvla_episode_seeds"),
                           (tmp_path / "data/hands/meta/info.json", "uvla_generator")):
        info = json.loads(info_path.read_text())
        del info[key]
        info_path.write_text(json.dumps(info))
    (tmp_path / "data/vl/uvla_vl.json").unlink()
    refused = run(*args)
    assert refused.exit_code == 2 and "datasets[0].path" in refused.output and "--redo-incomplete" in refused.output
    assert (tmp_path / "data/nav/meta/info.json").is_file()  # nothing deleted unasked
    redone = run(*args, "--redo-incomplete")
    assert redone.exit_code == 0, redone.output
    assert redone.output.count("interrupted creation") == 3 and redone.output.count("created:") == 3
    assert run(*args).output.count("exists (kept)") == 3


def test_prepare_without_a_create_entry_is_a_clean_error(data_root, tmp_path):
    result = run("prepare", data_root / "mini.yaml", "--data-root", tmp_path)
    assert result.exit_code == 2 and "datasets[0].create" in result.output


def test_piped_stats_keep_long_cells_whole(tmp_path):
    """Redirected to a log (no terminal, no COLUMNS), the table must not cut names to 'a_long…' at rich's 80 columns."""
    import os
    import subprocess
    import sys

    from unified_vla.data.fake import write_fake_dataset

    write_fake_dataset(tmp_path / "arm", "widowx", [5], image_size=8)
    long_name = "widowx_pick_place_start_frames_only"
    (tmp_path / "piped.yaml").write_text(textwrap.dedent(f"""\
        name: piped
        datasets:
          - {{path: arm, name: {long_name}, weight: 1, stages: [cpt]}}
        """))
    env = {key: value for key, value in os.environ.items() if key != "COLUMNS"}
    result = subprocess.run([sys.executable, "-m", "unified_vla.cli.main", "data", "stats", str(tmp_path / "piped.yaml"),
                             "--data-root", str(tmp_path)], capture_output=True, text=True, env=env)
    assert result.returncode == 0, result.stderr
    assert long_name in result.stdout and "…" not in result.stdout
