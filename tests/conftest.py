"""Emulated rigs for the tests: one in this process (its finger reachable), one as a real subprocess."""

from __future__ import annotations

import queue
import subprocess
import threading

import pytest

from exo_driver import serial_link
from exo_driver.emulator import serve_emulator
from exo_driver.standin_finger import StandInFinger
from tests.emulated_rigs import EMULATOR_SEED, EXO, InProcessEmulator


@pytest.fixture(autouse=True)
def patient_link_timeout(monkeypatch):
    """The product declares a link lost after 100 ms without telemetry. On a shared, loaded
    test machine a thread can stall that long, so tests that are not about link loss allow
    more; the link-loss tests pass PRODUCT_LINK_TIMEOUT_S explicitly."""
    monkeypatch.setattr(serial_link, "LINK_TIMEOUT_S", 2.0)


@pytest.fixture
def emulator():
    """An emulator on a pty in a thread of this process, backed by a stand-in finger."""
    finger, stop, ready = StandInFinger(), threading.Event(), queue.Queue()
    thread = threading.Thread(target=serve_emulator, args=(finger,),
                              kwargs=dict(seed=EMULATOR_SEED, stop=stop, on_ready=ready.put), daemon=True)
    thread.start()
    yield InProcessEmulator(ready.get(timeout=10), finger, EMULATOR_SEED)
    stop.set()
    thread.join(timeout=10)


@pytest.fixture
def emulator_process():
    """`exo-session rig emulate` as a user starts it; yields (process, device path)."""
    process = subprocess.Popen([EXO, "rig", "emulate", "--seed", str(EMULATOR_SEED)], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    path = process.stdout.readline().strip()
    assert path.startswith("/dev/"), process.stderr.read() if process.poll() is not None else path
    yield process, path
    if process.poll() is None:
        process.kill()
    process.wait(timeout=10)
