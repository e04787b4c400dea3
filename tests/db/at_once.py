"""`exo-session ARGS` in several processes let go at the same instant.

Each is a process of its own (its own connections and locks), forked from a forkserver that
has imported everything a command needs once: they are ready within milliseconds, so the race
is the commands', not Python's start-up, and the suite does not pay an interpreter's imports
for every one of them.
"""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path

#: What a command imports before it touches the record (imported once, by the forkserver).
PRELOAD = [
    "alembic.command",
    "app.cli",
    "app.commands.patient",
    "app.commands.run",
    "db.recorder",
    "db.store",
    "exo_driver.runtime.session_builder",
    "tests.db.at_once",  # the children's targets, below
]

#: Processes forked from a server that imported PRELOAD (a test's own targets may use it too).
CONTEXT = multiprocessing.get_context("forkserver")
CONTEXT.set_forkserver_preload(PRELOAD)


def _command(argv: list[str], environ: dict[str, str], ready: Path, go: Path, out: Path, err: Path) -> None:
    """In the child: the test's environment, stdout and stderr to files, then `main(argv)` once GO exists."""
    from app.cli import main

    os.environ.clear()
    os.environ.update(environ)
    for fd, path in ((1, out), (2, err)):
        os.dup2(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC), fd)
    sys.stdout = open(1, "w", encoding="utf-8", closefd=False)  # noqa: SIM115  (the process's own, to its end)
    sys.stderr = open(2, "w", encoding="utf-8", closefd=False)  # noqa: SIM115
    ready.touch()
    while not go.exists():
        time.sleep(0.001)
    sys.exit(main(argv))


def connect_once_go_exists(url: str, go: Path) -> None:
    """In a child: connect to `url` (the record's SQLite settings, WAL among them) once GO exists."""
    from db.engine import create_record_engine

    while not go.exists():
        time.sleep(0.0005)
    with create_record_engine(url).connect():
        pass


def at_once(folder: Path, count: int, argv: list[str]) -> list[subprocess.CompletedProcess]:
    """`exo-session ARGV` in `count` processes let go together; each one's exit code and output."""
    go = folder / "go"
    names = [(folder / f"ready-{n}", folder / f"out-{n}", folder / f"err-{n}") for n in range(count)]
    processes = [
        CONTEXT.Process(target=_command, args=(argv, dict(os.environ), ready, go, out, err))
        for ready, out, err in names
    ]
    for process in processes:
        process.start()
    deadline = time.monotonic() + 300  # only a hang ends here
    while not all(ready.exists() for ready, _, _ in names):
        assert all(p.exitcode is None for p in processes), "a process ended before it was ready"
        assert time.monotonic() < deadline, "the processes never got ready"
        time.sleep(0.01)
    go.touch()
    for process in processes:
        process.join(timeout=600)
        assert process.exitcode is not None, "a process never ended"
    return [
        subprocess.CompletedProcess(argv, process.exitcode, out.read_text(), err.read_text())
        for process, (_, out, err) in zip(processes, names, strict=True)
    ]
