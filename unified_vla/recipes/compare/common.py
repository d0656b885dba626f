"""What the comparison's runner and report share: the evaluated splits and atomic JSON writes."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

SPLITS = ("train", "heldout")


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` to ``path`` atomically: a killed write leaves the old file or none, never half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    partial.write_text(json.dumps(data, indent=2))
    os.replace(partial, path)
