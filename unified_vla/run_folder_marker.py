"""The mark a command leaves in its ``--out`` folder, so that ``--fresh`` deletes only what that command wrote.

``uvla demo --fresh --out DIR`` and ``uvla compare ... --fresh --out DIR`` used to ``rmtree(DIR)``: whatever the user
had pointed ``--out`` at went with it (a ``thesis/chapter1.txt`` did). Now each command writes a marker file of its
own (``.uvla-demo``, ``.uvla-compare``) into its folder before any work, and ``--fresh`` clears a folder only when

* the folder holds that marker (a folder without it that is not empty is not known to be the command's), and
* every entry at its top level is one the command writes (``Layout``: names, and whether each is a file or a folder).

Otherwise it refuses in one line (a ``ConfigError``) naming the first foreign file, and deletes nothing. The check is
on the top level only: what lies inside the command's own folders (run folders, datasets) is written by the trainer
and the collectors, whose layouts change more often than the command's. A layout that goes stale (a command that
starts writing a new top-level entry) makes ``--fresh`` refuse, never delete too much. Folders written before the
marker existed are refused too, with a message telling the user to delete them by hand: nothing proves they are the
command's own.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

from unified_vla.errors import ConfigError

MARKER_PREFIX = ".uvla-"


@dataclass(frozen=True)
class Layout:
    """What one command writes at the top level of its ``--out`` folder.

    ``files`` / ``folders``: regular expressions a whole name must match (``re.fullmatch``); a name matching as a
    file but found as a folder (or the other way round, or a symbolic link, which no command writes there) is
    foreign."""

    kind: str  # "demo", "compare": the marker is .uvla-<kind>
    command: str  # "uvla demo": how messages name the command
    files: tuple[str, ...] = ()
    folders: tuple[str, ...] = ()

    @property
    def marker(self) -> str:
        return f"{MARKER_PREFIX}{self.kind}"

    def owns(self, entry: Path) -> bool:
        """Whether ``entry`` (a top-level entry of the out folder) is one the command writes."""
        name = entry.name
        if name == self.marker or re.fullmatch(re.escape(self.marker) + r"\.\d+\.tmp", name):  # or its partial write
            return entry.is_file() and not entry.is_symlink()
        if entry.is_symlink():
            return False
        patterns = self.folders if entry.is_dir() else self.files if entry.is_file() else ()
        return any(re.fullmatch(pattern, name) for pattern in patterns)


def write_marker(out: Path, layout: Layout) -> None:
    """Create ``out`` if needed and leave the command's marker in it (kept if present), before the command writes
    anything else there, so an interrupted first run is already recognisable as the command's own."""
    _check_is_folder(out, layout)
    out.mkdir(parents=True, exist_ok=True)
    path = out / layout.marker
    if path.is_file() and _marker_kind(path) == layout.kind:
        return
    partial = out / f"{layout.marker}.{os.getpid()}.tmp"
    partial.write_text(json.dumps({"kind": layout.kind, "written_by": layout.command,
                                   "note": f"{layout.command} --fresh clears this folder only while it holds nothing "
                                           f"but what {layout.command} writes"}, indent=2) + "\n")
    os.replace(partial, path)


def foreign_entry(out: Path, layout: Layout) -> Path | None:
    """The first entry of ``out`` (sorted by name) that the command did not write, or None: the folder is the
    command's own (or empty). A foreign folder is named by the first file inside it, where it has one."""
    for entry in sorted(out.iterdir(), key=lambda p: p.name):
        if not layout.owns(entry):
            return _first_file(entry)
    return None


def clear_for_fresh(out: Path, layout: Layout) -> None:
    """``--fresh``: empty ``out`` when it holds only what the command writes, with its marker; else refuse in one
    line, naming the first foreign file, before deleting anything. An absent or empty folder is left as it is."""
    _check_is_folder(out, layout)
    if not out.exists() or not any(out.iterdir()):
        return
    foreign = foreign_entry(out, layout)
    if foreign is not None:
        raise ConfigError("--fresh", str(foreign), f"{layout.command} does not write this in --out {out}, so --fresh "
                          f"deletes nothing there (it removes only what {layout.command} wrote); move it away, or "
                          "choose another --out")
    marker = out / layout.marker
    if not marker.is_file() or _marker_kind(marker) != layout.kind:
        raise ConfigError("--fresh", str(out), f"holds no {layout.marker} mark of {layout.command} (a folder written "
                          f"before {layout.command} marked its folders, or by something else), so --fresh deletes "
                          "nothing there; if it is an old output folder, delete it yourself to start over, or choose "
                          "another --out")
    for entry in sorted(out.iterdir(), key=lambda p: p.name):
        if entry.name == layout.marker:
            continue  # kept last and for good: an interrupted clear is still recognised as the command's folder
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


def _check_is_folder(out: Path, layout: Layout) -> None:
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", str(out), f"is a file, not a folder; {layout.command} writes into a folder "
                          "(choose another --out)")


def _marker_kind(path: Path) -> str | None:
    try:
        held = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    return held.get("kind") if isinstance(held, dict) else None


def _first_file(entry: Path) -> Path:
    """``entry`` itself unless it is a real folder holding a file: then the first such file, depth first by name."""
    if entry.is_symlink() or not entry.is_dir():
        return entry
    for root, dirs, files in os.walk(entry):
        dirs.sort()
        if files:
            return Path(root) / min(files)
    return entry
