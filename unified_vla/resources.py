"""Where the shipped data files are: prompts, mixtures, stage scripts and configs, env assets.

They live at the top of the checkout, where a reader looks for them (``prompts/``,
``data_mixtures/``, ``stages/``, ``envs/``). ``unified_vla/_shipped/`` holds one symlink to each, so
a wheel carries them as package data (setuptools copies a symlinked folder's files) and
``importlib.resources`` finds them the same way in an installed package and in a checkout: no
module looks them up through ``Path(__file__).parents``.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

SHIPPED_FOLDERS = ("prompts", "data_mixtures", "stages", "envs")


def shipped_dir(name: str) -> Path:
    """The shipped folder ``name`` (one of ``SHIPPED_FOLDERS``), as a resolved path."""
    if name not in SHIPPED_FOLDERS:
        raise ValueError(f"no shipped folder {name!r}; shipped: {', '.join(SHIPPED_FOLDERS)}")
    return Path(str(files("unified_vla") / "_shipped" / name)).resolve()
