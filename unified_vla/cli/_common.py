"""Shared CLI plumbing: user errors print one clear line instead of a traceback."""

from __future__ import annotations

import functools
import logging
import os
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import typer
import yaml
from rich.console import Console
from rich.markup import escape

from unified_vla.disk_space import DISK_FULL_ERRNOS, free_text
from unified_vla.errors import ConfigError, TrainingDiverged

# Piped or redirected output (a log, `| tee`) has no terminal width; rich would then fall back to 80 columns and cut
# table cells to "tab_p…". A wide fixed width keeps every cell whole; COLUMNS, when set, still wins.
_PIPED_WIDTH = None if sys.stdout.isatty() or "COLUMNS" in os.environ else 200
console = Console(width=_PIPED_WIDTH)
err_console = Console(stderr=True, width=_PIPED_WIDTH)



class _ConsoleLines(logging.Handler):
    """Shows the library's progress records (``unified_vla.reporting``) as console lines."""

    def emit(self, record: logging.LogRecord) -> None:
        console.print(record.getMessage(), markup=False)


def _show_progress_on_the_console() -> None:
    from unified_vla.reporting import PROGRESS

    if not any(isinstance(handler, _ConsoleLines) for handler in PROGRESS.handlers):
        PROGRESS.addHandler(_ConsoleLines())
    PROGRESS.setLevel(logging.INFO)
    PROGRESS.propagate = False


_show_progress_on_the_console()

F = TypeVar("F", bound=Callable[..., Any])

EXIT_USER_ERROR = 2
EXIT_DIVERGED = 3  # a training run stopped because its loss / gradients / weights were no longer finite
EXIT_INTERRUPTED = 130  # Ctrl-C: 128 + SIGINT, as a shell reports it
INTERRUPTED_LINE = ("interrupted: what was saved is kept (a stage run continues with the same command and --resume; "
                    "a recipe — demo, compare, transfer — by running it again)")


def user_errors(func: F) -> F:
    """Decorate a command so a ``ConfigError`` prints ``error: ...`` on one line and exits with code 2
    (3 for a diverged run), and Ctrl-C says what is kept and how to continue instead of a traceback (130)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except ConfigError as err:
            # soft_wrap: one line however long (a path-heavy message would otherwise wrap at the console width)
            err_console.print(f"[bold red]error:[/] {escape(str(err))}", soft_wrap=True)
            raise typer.Exit(EXIT_DIVERGED if isinstance(err, TrainingDiverged) else EXIT_USER_ERROR) from None
        except yaml.YAMLError as err:  # a command-line value parsed as YAML (--set KEY=VALUE) outside the file path
            from unified_vla.yaml_files import yaml_problem

            err_console.print(f"[bold red]error:[/] a value is not valid YAML: {escape(yaml_problem(err))}", soft_wrap=True)
            raise typer.Exit(EXIT_USER_ERROR) from None
        except KeyboardInterrupt:
            err_console.print(f"[bold yellow]{INTERRUPTED_LINE}[/]", soft_wrap=True)
            raise typer.Exit(EXIT_INTERRUPTED) from None
        except OSError as err:
            if err.errno not in DISK_FULL_ERRNOS:
                raise
            err_console.print(f"[bold red]error:[/] {escape(disk_full_line(err))}", soft_wrap=True)
            raise typer.Exit(EXIT_USER_ERROR) from None

    return wrapper  # type: ignore[return-value]


def disk_full_line(err: OSError) -> str:
    """A full disk (or quota) met by a write the library does not wrap itself (a metrics line, a result JSON): the
    file, the error and the free space, in one line instead of a traceback. Checkpoint saves and ``collect`` catch it
    themselves first, to remove their partial files and say what was kept."""
    where = err.filename or os.getcwd()
    return f"{where}: {err.strerror or 'No space left on device'} ({free_text(where)}); free some space and run again"
