"""Independent training tasks of a recipe (``uvla compare --jobs``, ``uvla transfer --jobs``), N at once, one spawned
process each: a tiny model gains little from a second thread, much from a second process.

A task is ``(name, payload)``: ``work(*payload)`` runs in a worker, its output (file descriptors 1 and 2, so the env
processes it starts write there too) in ``LOG_DIR/<name>.log``. ``work`` writes its results where the recipe's own
one-process loop finds them complete and keeps them, so the caller runs that loop afterwards to read them: the
numbers are the same whichever way they were made.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable
from pathlib import Path

from unified_vla.reporting import say


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def _worker(pending, done, work: Callable, log_dir: str) -> None:
    """One process: takes tasks until the None sentinel; a failure is reported to the parent, which stops the rest."""
    import sys
    import traceback

    from unified_vla.reporting import print_progress_to

    print_progress_to(sys.stdout)  # file descriptor 1 is each task's log below
    while (task := pending.get()) is not None:
        name, payload = task
        log = Path(log_dir) / f"{name}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "a") as stream:
            os.dup2(stream.fileno(), 1)
            os.dup2(stream.fileno(), 2)
            try:
                work(*payload)
            except BaseException:  # noqa: BLE001 - reported to the parent, which stops the recipe
                traceback.print_exc()
                done.put((name, str(log), False))
                return
        done.put((name, str(log), True))


def run_in_workers(tasks: list[tuple[str, tuple]], jobs: int, work: Callable, log_dir: Path, what: str) -> None:
    """Run every task with ``jobs`` spawned processes, in the order given (the longest first balance best); ``work``
    must be a module-level function (the workers import it by name). A failed task stops the others and raises,
    naming its log and quoting its end; what the finished tasks wrote is kept."""
    import multiprocessing
    import queue

    context = multiprocessing.get_context("spawn")
    pending, done = context.Queue(), context.Queue()
    for task in tasks:
        pending.put(task)
    workers = [context.Process(target=_worker, args=(pending, done, work, str(log_dir)))
               for _ in range(min(jobs, len(tasks)))]
    for _ in workers:
        pending.put(None)
    say(f"{len(tasks)} {what}, {len(workers)} at a time (one process each); logs in {log_dir}")
    stop_on_term = threading.current_thread() is threading.main_thread()
    if stop_on_term:  # `kill` (SIGTERM) as Ctrl-C: the finally below then stops the workers too
        previous = signal.signal(signal.SIGTERM, _interrupt)
    for worker in workers:
        worker.start()
    failed, finished = None, False
    try:
        for _ in tasks:
            while True:
                try:
                    name, log, ok = done.get(timeout=5)
                    break
                except queue.Empty:  # check that the workers still live
                    if not any(w.is_alive() for w in workers) and done.empty():
                        raise RuntimeError(f"the --jobs workers exited before finishing; see the logs in "
                                           f"{log_dir}") from None
            if not ok:
                failed = (name, log)
                break
            say(f"{name}: done (log {log})")
        finished = failed is None
    finally:  # a failed task, Ctrl-C or an error here: no worker outlives this call (each task resumes on a re-run)
        if not finished:
            for worker in workers:
                worker.terminate()
        for worker in workers:
            worker.join()
        if stop_on_term:
            signal.signal(signal.SIGTERM, previous)
    if failed is not None:
        name, log = failed
        tail = "".join(Path(log).read_text().splitlines(keepends=True)[-15:])
        raise RuntimeError(f"{name} failed (its log: {log}); the others stopped, what is complete is kept. "
                           f"The log's end:\n{tail}")
