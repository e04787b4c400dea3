"""SIGTERM, SIGHUP or SIGKILL to `sim --all` or `compare` ends its pool workers with it: none is
left waiting on its pipe under PID 1."""

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.e2e.terminal import HANG_S

pytestmark = [
    pytest.mark.wall_clock,  # real processes, signalled while they work
    pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="a process's children are read from Linux's /proc"),
]

ROOT = Path(__file__).resolve().parents[2]


def children(pid: int) -> set[int]:
    found = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        found |= {int(c) for c in (task / "children").read_text().split()}
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"  # a zombie has ended; only its parent's wait is missing


@pytest.mark.parametrize(
    ("command", "number"),
    [
        (["sim", "--all", "--trials", "30"], signal.SIGTERM),
        (["compare", "--trials", "30"], signal.SIGHUP),
        (["compare", "--trials", "30"], signal.SIGKILL),  # no handler runs: each worker sees it is orphaned
    ],
    ids=["sim-all-SIGTERM", "compare-SIGHUP", "compare-SIGKILL"],
)
def test_a_signal_that_ends_the_command_ends_its_workers(tmp_path, command, number):
    program = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "app.cli",
            *command,
            "--workers",
            "2",
            *(["--out-dir", str(tmp_path)] if "sim" in command else []),
        ],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + HANG_S
    while len(workers := children(program.pid)) < 2:  # until both workers run
        assert program.poll() is None, program.stderr.read().decode()
        assert time.monotonic() < deadline, "the command never started its workers"
        time.sleep(0.05)
    program.send_signal(number)
    program.wait(timeout=HANG_S)
    assert program.returncode == -number  # ended as the signal ends a program: 128 + N to a shell
    deadline = time.monotonic() + HANG_S  # anew: a loaded machine may have spent the first on the start
    try:
        while left := {w for w in workers if alive(w)}:
            assert time.monotonic() < deadline, f"workers {sorted(left)} outlived the command"
            time.sleep(0.05)
    finally:  # a failure leaves nothing running behind the suite
        for worker in workers:
            with contextlib.suppress(ProcessLookupError):
                os.kill(worker, signal.SIGKILL)
