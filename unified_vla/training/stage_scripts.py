"""The stage scripts (``stages/t2a.py``, ``cpt.py``, ``sft.py``, ``rl.py``), loaded as modules.

Each stage is a script a reader follows top to bottom, runnable as ``python stages/<stage>.py`` or under
``torchrun``; the CLI and the recipes call the same script's ``main`` in-process. They live outside the
package (the product's layout) and are found as shipped files (``unified_vla.resources``).
"""

from __future__ import annotations

import importlib.util
import sys
from types import ModuleType

from unified_vla.errors import ConfigError
from unified_vla.resources import shipped_dir

STAGES_DIR = shipped_dir("stages")


def load_stage_module(stage: str) -> ModuleType:
    path = STAGES_DIR / f"{stage}.py"
    if not path.exists():
        raise ConfigError("stage", stage, f"no stage script at {path}")
    spec = importlib.util.spec_from_file_location(f"uvla_stage_{stage}", path)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    sys.modules[spec.name] = module  # dataclasses (and pickling) look a class's module up there
    spec.loader.exec_module(module)
    return module
