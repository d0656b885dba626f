"""No pickle is ever read from a file a user's folder can hold: unpickling runs whatever code the file names.

A planted ``latency_observation.pkl`` in a comparison folder ran its code on the next ``uvla compare`` (issue 38):
the observation is now an ``.npz`` read with ``allow_pickle=False``, the old file is never opened, and a scan of the
library's source (``unified_vla/``, ``stages/``, ``bench/``, ``diagnostics/``) fails on any call that could unpickle a file.
"""

from __future__ import annotations

import ast
import pickle
from pathlib import Path

import numpy as np
import pytest

from unified_vla.recipes.compare import runner as compare_runner
from unified_vla.recipes.compare.recipe import load_recipe
from unified_vla.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ("unified_vla", "stages", "bench", "diagnostics")

# module -> its calls that unpickle whatever they read (numpy / torch: unless told not to, below)
UNPICKLING = {"pickle": {"load", "loads", "Unpickler"}, "_pickle": {"load", "loads", "Unpickler"},
              "cPickle": {"load", "loads", "Unpickler"}, "dill": {"load", "loads"}, "cloudpickle": {"load", "loads"},
              "joblib": {"load"}, "shelve": {"open"}, "pandas": {"read_pickle"}}
NEEDS = {("numpy", "load"): ("allow_pickle", False), ("torch", "load"): ("weights_only", True)}


def unpickling_calls(source: str) -> list[tuple[int, str]]:
    """(line, what) of each call in ``source`` that could unpickle: ``pickle.load``/``loads`` (and their kin),
    ``np.load`` without ``allow_pickle=False``, ``torch.load`` without ``weights_only=True``; through any import
    alias (``import numpy as np``, ``from pickle import load as l``)."""
    tree = ast.parse(source)
    modules: dict[str, str] = {}  # local name -> module
    functions: dict[str, tuple[str, str]] = {}  # local name -> (module, function)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:  # import numpy as np -> np: numpy; import torch.serialization -> torch: torch
                modules[alias.asname or alias.name.split(".")[0]] = alias.name
        elif isinstance(node, ast.ImportFrom) and node.module:
            for alias in node.names:
                functions[alias.asname or alias.name] = (node.module, alias.name)
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        func = node.func
        if isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name) and func.value.id in modules:
            module, name = modules[func.value.id].split(".")[0], func.attr
        elif isinstance(func, ast.Attribute) and isinstance(func.value, ast.Attribute):  # torch.serialization.load
            root = func.value
            while isinstance(root, ast.Attribute):
                root = root.value
            if not (isinstance(root, ast.Name) and root.id in modules):
                continue
            module, name = modules[root.id].split(".")[0], func.attr
        elif isinstance(func, ast.Name) and func.id in functions:
            module, name = functions[func.id][0].split(".")[0], functions[func.id][1]
        else:
            continue
        if name in UNPICKLING.get(module, ()):
            found.append((node.lineno, f"{module}.{name}"))
        elif (module, name) in NEEDS:
            keyword, value = NEEDS[(module, name)]
            given = {k.arg: k.value for k in node.keywords}
            if not (keyword in given and isinstance(given[keyword], ast.Constant) and given[keyword].value is value):
                found.append((node.lineno, f"{module}.{name} without {keyword}={value}"))
    return found


@pytest.mark.parametrize("source, flagged", [
    ("import pickle\npickle.load(open('x', 'rb'))", True),
    ("import pickle\npickle.loads(b'')", True),
    ("import pickle as pk\npk.load(f)", True),
    ("from pickle import load\nload(f)", True),
    ("import numpy as np\nnp.load('x.npz')", True),
    ("import numpy as np\nnp.load('x.npy',\n        allow_pickle=True)", True),
    ("import numpy\nnumpy.load('x.npz', allow_pickle=False)", False),
    ("import numpy as np\nnp.load('x.npz', mmap_mode='r', allow_pickle=False)", False),
    ("import torch\ntorch.load('x.pt')", True),
    ("import torch\ntorch.load('x.pt', weights_only=False)", True),
    ("import torch\ntorch.serialization.load('x.pt')", True),
    ("import torch\ntorch.load('x.pt', weights_only=True, map_location='cpu')", False),
    ("import pandas as pd\npd.read_pickle('x')", True),
    ("import pickle\npickle.dumps(1)  # writing runs nothing on read-back here", False),
    ("import json\njson.load(f)", False),
])
def test_the_scan_flags_what_could_unpickle(source, flagged):
    """The scan below can fail: each way in is caught, the safe forms pass."""
    assert bool(unpickling_calls(source)) is flagged, source


def test_the_library_never_unpickles_a_file():
    offenders = []
    for folder in LIBRARY:
        for path in sorted((ROOT / folder).rglob("*.py")):
            for line, what in unpickling_calls(path.read_text()):
                offenders.append(f"{path.relative_to(ROOT)}:{line}: {what}")
    assert offenders == [], "calls that could unpickle a file (use .npz with allow_pickle=False, safetensors, JSON, " \
                            "torch.load(weights_only=True)):\n" + "\n".join(offenders)


class _Planted:
    """Unpickling this writes a file: the stand-in for a planted pickle's arbitrary code."""

    def __init__(self, sentinel: Path):
        self.sentinel = sentinel

    def __reduce__(self):
        return (Path.write_text, (self.sentinel, "the planted pickle ran"))


def test_a_planted_pickle_in_a_comparison_folder_does_not_run(tmp_path):
    """The old observation file, planted (as a comparison folder could be given one): a re-run measuring latency makes
    the observation again, never unpickling the file, which is left as it was."""
    out, sentinel = tmp_path / "comparison", tmp_path / "ran.txt"
    planted = out / "data" / "latency_observation.pkl"  # where uvla compare kept it, as a pickle
    planted.parent.mkdir(parents=True)
    planted.write_bytes(pickle.dumps(_Planted(sentinel)))
    pickle.loads(planted.read_bytes())  # the plant works: unpickled, it runs
    assert sentinel.exists()
    sentinel.unlink()
    recipe = load_recipe("quick")
    observation = compare_runner.fixed_observation(recipe, out)
    assert not sentinel.exists()
    assert isinstance(observation, dict) and observation["env"] == recipe.envs[0]
    assert planted.read_bytes() == pickle.dumps(_Planted(sentinel))  # not touched either
    saved = out / "data" / "latency_observation.npz"
    assert saved.exists()
    again = compare_runner.fixed_observation(recipe, out)  # kept: the same input for every preset
    assert again["instruction"] == observation["instruction"] and again["embodiment"] == observation["embodiment"]
    np.testing.assert_array_equal(again["state"], observation["state"])
    assert list(again["images"]) == list(observation["images"])
    for view, image in observation["images"].items():
        assert image.dtype == np.uint8 and image.ndim == 3
        np.testing.assert_array_equal(again["images"][view], image)
    with np.load(saved, allow_pickle=False) as data:  # nothing in it needs pickle
        assert {data[key].dtype.kind for key in data.files} <= set("biufU")


def test_an_observation_file_of_object_arrays_is_refused_in_one_line(tmp_path):
    """An .npz that needs pickle to read (object arrays hold pickles) is refused naming the path, never unpickled."""
    sentinel = tmp_path / "ran.txt"
    path = tmp_path / "data" / "latency_observation.npz"
    path.parent.mkdir(parents=True)
    with path.open("wb") as stream:
        np.savez(stream, meta=np.array([_Planted(sentinel)], dtype=object), state=np.zeros(3))
    with pytest.raises(ConfigError) as err:
        compare_runner.fixed_observation(load_recipe("quick"), tmp_path)
    assert not sentinel.exists()
    message = str(err.value)
    assert str(path) in message and "never unpickled" in message and "\n" not in message
    path.write_bytes(b"not a zip file")
    with pytest.raises(ConfigError, match="not an observation uvla compare wrote"):
        compare_runner.fixed_observation(load_recipe("quick"), tmp_path)
