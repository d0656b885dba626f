"""An installed package works outside a checkout: the shipped files travel inside the wheel.

The prompts, mixtures, stage scripts and configs and env assets live at the top of the checkout;
``unified_vla/_shipped/`` links to them and ``unified_vla.resources`` finds them with
``importlib.resources``. These tests build the wheel the way ``pip install .`` does and check that
it carries every shipped file, and (slow) run the quick demo from a fresh venv the wheel is installed
into, in another directory.
"""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from unified_vla.resources import SHIPPED_FOLDERS, shipped_dir

ROOT = Path(__file__).resolve().parents[1]


def _git_files(folder: str) -> set[str]:
    out = subprocess.run(["git", "-C", str(ROOT), "ls-files", folder], capture_output=True, text=True, check=True)
    return {line for line in out.stdout.splitlines() if line}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "--wheel-dir", str(out), str(ROOT)], check=True, capture_output=True, cwd=out)
    (built,) = out.glob("unified_vla-*.whl")
    return built


def test_shipped_folders_resolve_to_the_checkouts_top_level_folders():
    for name in SHIPPED_FOLDERS:
        assert shipped_dir(name) == (ROOT / name).resolve()
    with pytest.raises(ValueError, match="no shipped folder 'bogus'"):
        shipped_dir("bogus")


def test_no_module_finds_shipped_files_through_its_own_path():
    offenders = []
    for path in (ROOT / "unified_vla").rglob("*.py"):
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if "__file__" in line and any(f'"{name}"' in line for name in SHIPPED_FOLDERS):
                offenders.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not offenders, "use unified_vla.resources.shipped_dir:\n" + "\n".join(offenders)


def test_the_wheel_carries_every_shipped_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder in SHIPPED_FOLDERS:
        tracked = _git_files(folder)
        assert tracked, folder
        missing = sorted(f for f in tracked if f"unified_vla/_shipped/{f}" not in names)
        assert not missing, f"the wheel lacks {missing[:5]}"
    assert "unified_vla/models/assets/tokenizer/tokenizer.json" in names
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]


@pytest.mark.slow
def test_a_fresh_venv_with_the_wheel_runs_the_quick_demo_from_another_directory(wheel, tmp_path):
    """``pip install`` of the wheel into a new venv, run from a folder with no checkout in sight: every prompt,
    mixture, config and asset must come from the package. The dependencies (torch & co., ~8 GB) are this
    environment's, reached through a path file; its editable install of the checkout is not (a path file's own
    path files are never processed), which the first check proves."""
    import sysconfig

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, capture_output=True)
    python = venv / "bin" / "python"
    fresh_site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                check=True, capture_output=True, text=True).stdout.strip()
    ours = sysconfig.get_paths()["purelib"]
    (Path(fresh_site) / "uvla_dependencies.pth").write_text(ours + "\n")
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", "--no-deps", "--no-index", str(wheel)],
                   check=True, capture_output=True)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    where = subprocess.run([str(python), "-c", "import unified_vla; print(unified_vla.__file__)"],
                           cwd=work, env=env, capture_output=True, text=True, check=True)
    assert where.stdout.strip().startswith(fresh_site), where.stdout
    demo = subprocess.run([str(venv / "bin" / "uvla"), "demo", "--quick", "--out", str(work / "demo")],
                          cwd=work, env=env, capture_output=True, text=True, timeout=1800)
    assert demo.returncode == 0, demo.stdout[-3000:] + demo.stderr[-3000:]
    assert (work / "demo" / "summary.json").is_file()
