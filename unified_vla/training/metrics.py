"""Metrics to JSONL (for scripts) and TensorBoard event files (for people), in the run folder."""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

METRICS_FILE = "metrics.jsonl"


class MetricsLogger:
    """Appends one JSON object per logged step to ``RUN/metrics.jsonl`` and mirrors scalars to
    TensorBoard under ``RUN/tb``. Only rank 0 writes (pass ``enabled=False`` elsewhere)."""

    def __init__(self, run_dir: str | Path, enabled: bool = True, tensorboard: bool = True,
                 resume_step: int | None = None) -> None:
        """``resume_step``: the step of the checkpoint a resumed run continues from. The rows logged after it by the
        run that stopped (killed between a log and its next checkpoint) are logged again by this one, so they are
        dropped first (``truncate_metrics``), and TensorBoard is told to discard its events past that step too."""
        self.run_dir = Path(run_dir)
        self.enabled = enabled
        self._writer = None
        if enabled:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            if resume_step is not None:
                truncate_metrics(self.run_dir, resume_step)
            self._jsonl = open(self.run_dir / METRICS_FILE, "a", buffering=1)
            if tensorboard:
                from torch.utils.tensorboard import SummaryWriter

                self._writer = SummaryWriter(log_dir=str(self.run_dir / "tb"),
                                             purge_step=None if resume_step is None else resume_step + 1)

    def log(self, step: int, metrics: dict[str, Any]) -> None:
        if not self.enabled:
            return
        clean = {k: _scalar(v) for k, v in metrics.items()}
        self._jsonl.write(json.dumps({"step": step, "time": round(time.time(), 3), **clean}) + "\n")
        if self._writer is not None:
            for key, value in clean.items():
                if isinstance(value, float | int) and not isinstance(value, bool) and math.isfinite(value):
                    self._writer.add_scalar(key, value, step)

    def close(self) -> None:
        if self.enabled:
            self._jsonl.close()
            if self._writer is not None:
                self._writer.close()


def truncate_metrics(run_dir: str | Path, step: int) -> int:
    """Keep the rows of ``RUN/metrics.jsonl`` up to ``step`` (the checkpoint a resume starts from) and drop the rest,
    returning how many were dropped. A run killed after logging a step but before that step's checkpoint was in
    place logs it again when resumed: without this, ``metrics.jsonl`` held it twice (RL: iteration 3 twice). A line
    that does not parse (the torn end of a killed write) is dropped too. The file is replaced in one rename, so a kill
    during the truncation leaves the old file or the new one."""
    path = Path(run_dir) / METRICS_FILE
    if not path.is_file():
        return 0
    lines = path.read_text().splitlines()
    kept = [line for line in lines if _step_of(line) is not None and _step_of(line) <= step]
    dropped = sum(1 for line in lines if line.strip()) - len(kept)
    if dropped:
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text("".join(line + "\n" for line in kept))
        os.replace(tmp, path)
    return dropped


def _step_of(line: str) -> int | None:
    try:
        row = json.loads(line)
    except ValueError:
        return None
    step = row.get("step") if isinstance(row, dict) else None
    return step if isinstance(step, int) and not isinstance(step, bool) else None


def read_metrics(run_dir: str | Path) -> list[dict[str, Any]]:
    path = Path(run_dir) / METRICS_FILE
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _scalar(value: Any) -> Any:
    if hasattr(value, "item"):
        return value.item()
    return value
