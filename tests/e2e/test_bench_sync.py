"""`python -m bench sync` fails when it should: nonzero when a consistency check fails, and its devices
sync again until every session has gone (issue 28, item 7). The load itself is too long for the suite."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from bench import sync_load
from bench.sync_load import DeviceResult, Holdings

ROOT = Path(__file__).resolve().parents[2]


def test_python_m_bench_exits_nonzero_when_the_sync_bench_fails():
    """Before: `python -m bench sync` printed NO for every check and exited 0 (its status was dropped)."""
    failing = (
        "import runpy, sys; import bench.sync_load as s; "
        "s.main = lambda argv=None: print('checks: NO') or 1; "
        "sys.argv = ['bench', 'sync']; runpy.run_module('bench', run_name='__main__')"
    )
    ran = subprocess.run([sys.executable, "-c", failing], cwd=ROOT, capture_output=True, text=True)
    assert ran.returncode == 1 and "checks: NO" in ran.stdout
    assert ran.stderr.strip().splitlines()[-1] == "bench: sync failed"


def result(home: str, pushed: int, left: int, error: str | None = None) -> DeviceResult:
    return DeviceResult(home, pushed, 0, error, left, 0.0, 1.0, [])


def test_every_check_must_hold_a_session_doubled_or_a_device_left_behind_fails():
    devices = [result("a", 3, 0), result("b", 3, 0)]
    homes = Holdings(7, 7, 70, 700, 7000, "same")
    assert sync_load.print_checks(devices, homes, 0, homes)
    doubled = Holdings(8, 7, 70, 700, 7000, "same")
    assert not sync_load.print_checks(devices, doubled, 0, homes)
    behind = [result("a", 3, 0), result("b", 2, 1, "server unreachable: no answer in time")]
    assert not sync_load.print_checks(behind, homes, 0, homes)
    assert not sync_load.print_checks(devices, homes, 5, homes)  # chunks left staged


def test_devices_left_with_sessions_unsynced_sync_again_until_all_have(monkeypatch):
    rounds: list[list[str]] = []
    left = {"a": [1, 0], "b": [2, 1, 0], "c": [0]}  # what each device's next sync leaves unsynced

    def run_load(homes, processes):
        rounds.append([Path(h).name for h in homes])
        done = []
        for home in homes:
            name = Path(home).name
            remaining = left[name].pop(0)
            done.append(result(name, 1, remaining, "gave up" if remaining else None))  # one session went each time
        return done, 0.0, 0.0

    monkeypatch.setattr(sync_load, "run_load", run_load)
    results, _, _, again = sync_load.sync_until_done([Path("a"), Path("b"), Path("c")], 2)
    assert rounds == [["a", "b", "c"], ["a", "b"], ["b"]] and again == [2, 1]
    final = {r.home: r for r in results}
    assert {h: (r.pushed, r.left_unsynced, r.error) for h, r in final.items()} == {
        "a": (2, 0, None),
        "b": (3, 0, None),
        "c": (1, 0, None),
    }
