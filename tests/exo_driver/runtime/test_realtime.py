"""Real-time scheduling of the loop's and the reader's threads: granted where allowed, said why not, put back."""

import os
import subprocess
import sys
import threading

import pytest

from exo_driver.real_rig.serial_link import SerialLink
from exo_driver.runtime import realtime
from exo_driver.runtime.realtime import LOOP_PRIORITY, is_realtime, request_realtime
from tests.emulated_rigs import in_a_thread, realtime_allowed

pytestmark = pytest.mark.wall_clock  # threads at real-time priority


def test_the_block_runs_real_time_where_granted_and_the_thread_is_put_back():
    def probe():
        with realtime.realtime(LOOP_PRIORITY) as refused:
            inside = is_realtime(), os.sched_getparam(0).sched_priority
            child = subprocess.run(
                [sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                capture_output=True,
                text=True,
                check=True,
            ).stdout.strip()
        return refused, inside, child, is_realtime()

    refused, (inside, priority), child, after = in_a_thread(probe)
    assert (refused is None) == realtime_allowed()
    assert inside == (refused is None) and after is False
    if refused is None:
        assert priority == LOOP_PRIORITY
    assert child == str(os.SCHED_OTHER)  # a process started from the loop's thread does not inherit it
    assert not is_realtime()  # the test's own thread was never touched


def test_a_refusal_is_one_line_naming_the_limit_and_what_it_means(monkeypatch):
    def refuse(*_):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(realtime.os, "sched_setscheduler", refuse)
    refused = request_realtime(LOOP_PRIORITY)
    assert "real-time priority 20 was refused" in refused and "rtprio limit is" in refused
    assert "normal priority" in refused and "\n" not in refused


def test_the_rig_reader_thread_runs_real_time_where_granted(emulator):
    link = SerialLink(emulator.path)
    link.open()
    try:
        policy = os.sched_getscheduler(link._reader.native_id) & ~os.SCHED_RESET_ON_FORK
        assert (policy == os.SCHED_FIFO) == (link.realtime_refused is None) == realtime_allowed()
    finally:
        link.close()


def test_an_emulator_served_on_this_thread_leaves_it_as_it_was():
    from exo_driver.emulator.pty_device import PtyEmulator

    seen = []

    class Device:
        def receive(self, data, now_us):
            pass

        def tick(self, now_us):
            seen.append(is_realtime())
            stop.set()
            return b""

    stop = threading.Event()
    pty = PtyEmulator(Device())
    try:
        in_a_thread(lambda: (pty.serve(stop), seen.append(is_realtime())))
    finally:
        pty.close()
    assert seen == [realtime_allowed(), False]
