"""Progress lines of long library work (collection, data preparation, recipes), through ``logging``.

Library code never prints and never imports the command line: it reports here, on the ``uvla.progress``
logger, and the CLI shows those records on its console (``cli/_common``). A script or notebook sees them
as ordinary log records (``logging.basicConfig(level=logging.INFO)`` to show them).
"""

from __future__ import annotations

import logging

PROGRESS = logging.getLogger("uvla.progress")


def say(message: str) -> None:
    """One progress line (plain text: no console markup)."""
    PROGRESS.info(message)


def print_progress_to(stream) -> None:
    """Show the progress lines on ``stream`` (a worker process with no console: its log file)."""
    if not any(getattr(handler, "stream", None) is stream for handler in PROGRESS.handlers):
        handler = logging.StreamHandler(stream)
        handler.setFormatter(logging.Formatter("%(message)s"))
        PROGRESS.addHandler(handler)
    PROGRESS.setLevel(logging.INFO)
    PROGRESS.propagate = False
