"""SerialRig through real pyserial to emulators on ptys: handshake, readings, commands, link loss."""

import os
import select
import signal
import threading
import tty
from dataclasses import replace

import pytest

from exo_driver.emulator.emulated_firmware import FW_MAX_PRESSURE_COUNTS
from exo_driver.emulator.pty_device import EmulatedDevice
from exo_driver.real_rig import wire
from exo_driver.real_rig.calibration import CalibrationError, CalibrationStore, LinearMap
from exo_driver.real_rig.serial_link import LINK_TIMEOUT_S as PRODUCT_LINK_TIMEOUT_S
from exo_driver.real_rig.serial_link import LinkMonitor, RigError, SerialLink
from exo_driver.real_rig.serial_rig import READ_WAIT_S, SerialRig
from exo_driver.real_rig.wire import FrameDecoder, HelloReply, Status, Telemetry, encode_frame
from exo_driver.runtime.clock import MonotonicClock
from exo_driver.runtime.rig_interface import RELEASE, RigCommand
from tests.emulated_rigs import EMULATOR_SEED, served, true_calibration
from tests.standin_finger import StandInFinger

pytestmark = pytest.mark.wall_clock  # real pyserial to real ptys, with the link's timeouts

#: How long a test waits for what it is waiting for (a reading, a status, a frame): only a hang
#: lasts this long. A busy machine delays the event, it does not fail the test.
HANG_S = 60.0


def drive(rig, command, seconds):
    """Write `command` at 100 Hz for `seconds` of wall time (the device's watchdog needs it)."""
    clock = MonotonicClock()
    start = clock.now()
    readings = []
    for k in range(round(seconds * 100)):
        readings.append(rig.read())
        rig.write(command)
        clock.sleep_until(start + (k + 1) * 0.01)
    return readings


def drive_until(rig, command, done, what):
    """Write `command` at 100 Hz until `done()` (the device's watchdog needs the commands while
    it moves): however long a busy machine makes that, up to a hang (HANG_S)."""
    clock = MonotonicClock()
    deadline = clock.now() + HANG_S
    readings = []
    while not done():
        assert clock.now() < deadline, f"{what}: not within {HANG_S:g} s (link lost: {rig.link_lost_reason})"
        readings.append(rig.read())
        rig.write(command)
        clock.sleep_until(clock.now() + 0.01)
    return readings


def telemetry_frames(rig, count):
    """A condition: `count` more telemetry frames have come from the device since it was made
    (each is one tick of the device, whatever the host's pace)."""
    start = rig.link.latest().count
    return lambda: rig.link.latest().count >= start + count


class LinkClock:
    """The link's clock, moved on by the test alone: silence and write failures are judged on it,
    not on how long this process stood still."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


def drive_ticks(rig, clock, command, ticks):
    """Write `command` `ticks` times, the link's clock 10 ms on each time, each once the device's
    next telemetry is in: on that clock the device is never silent for longer than a tick or two."""
    for _ in range(ticks):
        count = rig.link.latest().count
        rig.write(command)
        clock.now_s += 0.01
        try:
            rig.link.next_telemetry(after=count, timeout_s=HANG_S)
        except RigError:
            assert rig.link_lost, "no telemetry from the device"
            return


def wait_for_status(rig, bit, seconds=HANG_S):
    clock = MonotonicClock()
    deadline = clock.now() + seconds
    while not (rig.status is not None and rig.status & bit):
        assert clock.now() < deadline, f"no {bit!r} within {seconds} s, status {rig.status!r}"
        clock.sleep_until(clock.now() + 0.01)


# ---- link health on a synthetic clock --------------------------------------------------------


def test_link_monitor_declares_loss_only_after_100_ms_of_silence_and_latches():
    monitor = LinkMonitor(0.1)
    assert not monitor.check(5.0)  # not armed before the first telemetry
    monitor.heard(10.0)
    assert not monitor.check(10.1)
    assert monitor.check(10.1001)
    assert "no telemetry for 0.100 s" in monitor.reason and monitor.event.is_set()
    monitor.heard(10.2)  # telemetry after the loss does not bring the link back
    assert monitor.check(10.2) and monitor.last_heard_s == 10.0


def test_the_first_reason_for_a_loss_wins():
    monitor = LinkMonitor(0.1)
    monitor.lose("the port /dev/x went away")
    monitor.lose("no telemetry")
    assert monitor.reason == "the port /dev/x went away"


# ---- against the in-process emulator ---------------------------------------------------------


def test_readings_are_calibrated_si_values_of_the_finger(emulator):
    rig = SerialRig(emulator.path, true_calibration())
    info = rig.start()
    assert info.name == emulator.path and info.firmware_version == "1.1.0-emulator" and info.simulated
    finger = emulator.finger
    try:
        moved = drive_until(
            rig, RigCommand(duty=(0.4, 0.3)), lambda: min(finger.piston_m) > 1e-3, "both pistons 1 mm out"
        )
        # At rest: 30 ticks of the device with the motors off (the pistons' lag is 20 ms).
        readings = moved + drive_until(rig, RigCommand(), telemetry_frames(rig, 30), "30 ticks at rest")
        readings.append(rig.read())
    finally:
        rig.close()
    got = [r for r in readings if r is not None]
    times = [r.t_s for r in got]
    assert times == sorted(set(times))  # never the same telemetry twice
    last = got[-1]
    assert last.true_joint_deg is None
    assert last.piston_m == pytest.approx(tuple(finger.piston_m), abs=5e-5)
    assert last.joint_deg == pytest.approx(finger.joint_deg, abs=0.6)
    assert last.pressure_pa == pytest.approx(finger.pressure_pa, abs=250)
    assert finger.piston_m[0] > 1e-3 and finger.piston_m[1] > 1e-3


def test_release_then_stop_latches_the_motors_off_until_the_next_start(emulator):
    rig = SerialRig(emulator.path, true_calibration())
    rig.start()
    try:
        drive(rig, RigCommand(duty=(0.5, 0.5)), 0.5)
        rig.write(RELEASE)
        wait_for_status(rig, Status.RELEASED)
        assert max(emulator.finger.pressure_pa) < 300
        rig.stop()
        wait_for_status(rig, Status.ESTOP)
        drive(rig, RigCommand(duty=(0.5, 0.5)), 0.2)  # ignored after stop()
        assert max(emulator.finger.pressure_pa) < 300
        rig.start()  # a new handshake clears the device's E-stop latch
        finger = emulator.finger
        drive_until(rig, RigCommand(duty=(0.5, 0.0)), lambda: finger.pressure_pa[0] > 1000, "1 kPa after start()")
        assert emulator.finger.pressure_pa[0] > 1000
        assert wire.FaultCode.ESTOP in [f.code for f in rig.faults()]
    finally:
        rig.close()
    rig.stop()  # safe twice, and after close


def _writes_time_out_after_sending(port, when):
    """pyserial's write: the bytes go out, then SerialTimeoutException if the clock says so."""
    import serial

    real_write = port.write

    def write(data):
        real_write(data)
        if when():
            raise serial.SerialTimeoutException("Write timeout")

    port.write = write


def test_a_write_timed_out_by_a_host_pause_is_counted_not_a_lost_link(emulator):
    clock = LinkClock()  # the product's timeout, on a clock that a stall of this process does not move
    rig = SerialRig(emulator.path, true_calibration(), link_timeout_s=PRODUCT_LINK_TIMEOUT_S, clock=clock)
    rig.start()
    try:
        once = iter([True])
        _writes_time_out_after_sending(rig.link._port, lambda: next(once, False))
        drive_ticks(rig, clock, RigCommand(duty=(0.3, 0.3)), 30)
        assert not rig.link_lost
        assert rig.counters()["write_timeouts"] == 1
        assert emulator.finger.piston_m[0] > 1e-4  # the commands kept arriving
    finally:
        rig.close()


def test_writes_failing_for_longer_than_the_link_timeout_lose_the_link(emulator):
    clock = LinkClock()  # the device keeps talking on it: only the writes can lose the link
    rig = SerialRig(emulator.path, true_calibration(), link_timeout_s=PRODUCT_LINK_TIMEOUT_S, clock=clock)
    rig.start()
    try:
        _writes_time_out_after_sending(rig.link._port, lambda: True)
        drive_ticks(rig, clock, RigCommand(), round(3 * PRODUCT_LINK_TIMEOUT_S / 0.01))
        assert rig.link_lost and "cannot write" in rig.link.monitor.reason
    finally:
        rig.close()


def test_the_device_limits_come_from_the_calibration(emulator):
    rig = SerialRig(emulator.path, true_calibration())
    rig.start()
    try:
        applied = rig.link.applied
        calibration = true_calibration()
        expected = round(calibration.pressure_pa[0].counts(rig.limits.max_pressure_pa[0]))
        assert applied.limits[0].max_pressure_counts == min(expected, FW_MAX_PRESSURE_COUNTS)
        assert applied.limits[1].plunger_max_counts == round(calibration.piston_m[1].counts(0.015))
    finally:
        rig.close()


def _reading_of(rig, finger, angles):
    """What `rig` reads once the stand-in finger is held at `angles`."""
    rig.start()
    try:
        finger.bend(angles)
        return _reading_where(rig, lambda r: abs(r.joint_deg[1] - angles[1]) < 10)
    finally:
        rig.close()


def _reading_where(rig, condition, seconds=HANG_S):
    clock = MonotonicClock()
    deadline = clock.now() + seconds
    while (reading := rig.read()) is None or not condition(reading):
        assert clock.now() < deadline, "no such reading"
        clock.sleep_until(clock.now() + 0.005)
    return reading


def test_without_a_calibration_of_ones_own_the_rig_runs_on_its_factory_calibration(emulator, tmp_path):
    reading = _reading_of(SerialRig(emulator.path, CalibrationStore(tmp_path)), emulator.finger, (20.0, 45.0, 30.0))
    assert reading.joint_deg == pytest.approx((20.0, 45.0, 30.0), abs=0.6)
    assert reading.piston_m == pytest.approx(tuple(emulator.finger.piston_m), abs=5e-5)
    assert reading.pressure_pa == pytest.approx((0.0, 0.0), abs=250)
    assert not (tmp_path / "calibration").exists()


def test_ones_own_calibration_overrides_the_factory_one(emulator, tmp_path):
    truth = true_calibration()
    mcp = truth.joint_deg[0]
    own = replace(truth, joint_deg=(LinearMap(mcp.counts(10.0), mcp.per_count), *truth.joint_deg[1:]))  # 10° less
    store = CalibrationStore(tmp_path)
    store.save(own)
    reading = _reading_of(SerialRig(emulator.path, store), emulator.finger, (40.0, 45.0, 30.0))
    assert reading.joint_deg == pytest.approx((30.0, 45.0, 30.0), abs=0.6)


def test_a_damaged_factory_calibration_is_refused_and_nothing_moves(tmp_path):
    finger = StandInFinger()
    device = EmulatedDevice(finger, EMULATOR_SEED)
    record = bytearray(device.storage.record)
    record[9] ^= 0x01  # one bit of the MCP gain
    device.storage.record = bytes(record)
    with served(device) as path:
        piston = tuple(finger.piston_m)
        with pytest.raises(CalibrationError) as refused:
            SerialRig(path, CalibrationStore(tmp_path)).start()
        assert tuple(finger.piston_m) == piston
    assert str(refused.value) == (
        f"the rig {true_calibration().device_id} on {path} is not calibrated: the rig's "
        f"factory calibration is refused: its CRC does not match (the record is damaged, "
        f"or was written for another rig): run `exo-session rig calibrate --port {path}`"
    )


def test_a_rig_without_a_factory_calibration_says_how_to_calibrate(tmp_path):
    with served(EmulatedDevice(StandInFinger(), EMULATOR_SEED, factory_calibration=False)) as path:
        rig = SerialRig(path, CalibrationStore(tmp_path))
        with pytest.raises(CalibrationError, match=f"not calibrated: run `exo-session rig calibrate --port {path}`$"):
            rig.start()


def test_another_devices_calibration_is_refused(emulator):
    with pytest.raises(CalibrationError, match="calibration is for rig"):
        SerialRig(emulator.path, true_calibration(seed=99)).start()


def test_a_missing_port_is_one_clear_line():
    with pytest.raises(RigError, match="cannot open /dev/no-such-rig"):
        SerialRig("/dev/no-such-rig", true_calibration()).start()


# ---- against scripted devices ----------------------------------------------------------------


class ScriptedDevice:
    """A pty that answers HELLO with `reply` (or not at all) and then sends telemetry: every
    10 ms with `junk` before each frame, or, with stream=False, only when told to (`emit`)."""

    def __init__(self, reply: HelloReply | None, junk: bytes = b"", stream: bool = True) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self.reply, self.junk, self.stream = reply, junk, stream
        self.seq, self.now_us = 0, 0
        self.session = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def emit(self) -> None:
        self.seq += 1
        self.now_us += 10_000
        t = Telemetry(self.now_us, 0, (600, 600), (110, 110), (2700, 2700), (1500, 1500, 1500), 1, (0, 0), 0)
        os.write(self._master, self.junk + encode_frame(t, self.seq))

    def _serve(self) -> None:
        decoder = FrameDecoder("device")
        while not self._stop.wait(0.01):
            if select.select([self._master], [], [], 0)[0]:
                for _, message in decoder.feed(os.read(self._master, 4096)):
                    if isinstance(message, wire.Configure) and self.session.is_set():
                        self.seq += 1
                        os.write(
                            self._master, encode_frame(wire.Configured(*message.values()[:4], message.limits), self.seq)
                        )
                    if isinstance(message, wire.Hello) and self.reply is not None:
                        self.seq += 1
                        os.write(self._master, encode_frame(self.reply, self.seq))
                        self.session.set()
                        if not self.stream:
                            self.emit()  # the first telemetry ends the host's handshake
            if self.session.is_set() and self.stream:
                self.emit()

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        os.close(self._master)
        os.close(self._slave)


@pytest.fixture
def scripted():
    devices = []

    def make(*args, **kwargs):
        devices.append(ScriptedDevice(*args, **kwargs))
        return devices[-1]

    yield make
    for device in devices:
        device.close()


def test_read_gives_each_telemetry_once_and_none_in_between(scripted):
    device = scripted(HelloReply(1, 0, 7, "1.0.0"), stream=False)
    calibration = replace(true_calibration(), device_id=f"{7:016x}")
    rig = SerialRig(device.path, calibration)
    rig.start()
    try:
        first = rig.read()
        assert first is not None and rig.read() is None
        count = rig.link.latest().count
        device.emit()
        rig.link.next_telemetry(after=count, timeout_s=HANG_S)
        second = rig.read()
        assert second is not None and second.t_s == pytest.approx(first.t_s + 0.01) and rig.read() is None
    finally:
        rig.close()


def test_read_waits_for_a_frame_landing_just_after_the_loop_looks_but_not_for_a_late_one(scripted):
    """The device's 100 Hz drifts past the loop's: a frame that lands while read() waits for it
    (READ_WAIT_S) is that tick's reading, not a missing one; one that comes after read() has
    returned is the next tick's. The device sends its frame from inside read()'s wait, once
    read() waits, and the wait then lasts until it has landed: what is tested is what read() does
    with a frame in its wait, not how fast this machine wakes a thread."""
    device = scripted(HelloReply(1, 0, 7, "1.0.0"), stream=False)
    rig = SerialRig(device.path, replace(true_calibration(), device_id=f"{7:016x}"))
    rig.start()
    try:
        first = rig.read()
        assert first is not None
        arrived = rig.link._telemetry_arrived
        wait_for, waits = arrived.wait_for, []

        def the_device_sends_while_read_waits(predicate, timeout=None):
            waits.append(timeout)
            device.emit()  # read() is waiting now: the frame lands in its wait
            return wait_for(predicate, HANG_S)

        arrived.wait_for = the_device_sends_while_read_waits
        try:
            caught = [rig.read() for _ in range(3)]
        finally:
            del arrived.wait_for  # the condition's own again
        assert waits == [READ_WAIT_S] * 3  # each read() found no new frame and waited
        assert [r.t_s for r in caught] == pytest.approx([first.t_s + 0.01 * k for k in (1, 2, 3)])

        count = rig.link.latest().count
        assert rig.read() is None  # nothing lands in its wait: not waited for beyond it
        device.emit()  # late: after read() returned
        rig.link.next_telemetry(after=count, timeout_s=HANG_S)
        late = rig.read()  # the next tick's reading
        assert late is not None and late.t_s == pytest.approx(first.t_s + 0.04)
    finally:
        rig.close()


def test_a_wrong_protocol_version_is_one_clear_line(scripted):
    device = scripted(HelloReply(2, 0, 1, "2.0.0"))
    with pytest.raises(RigError) as caught:
        SerialLink(device.path).open()
    assert str(caught.value) == (f"{device.path} speaks wire protocol 2, this exo-session speaks 1: update exo-session")


def test_a_silent_port_is_one_clear_line(scripted):
    device = scripted(None)
    with pytest.raises(RigError, match=f"no reply to HELLO from {device.path} within 0.3 s"):
        SerialLink(device.path, timeout_s=0.3).open()


def test_junk_on_the_line_is_counted_and_survived(scripted):
    raw = bytearray(wire.cobs.decode(encode_frame(wire.Fault(1, 0, 0, 0), 1)[:-1]))
    raw[-1] ^= 0x5A  # a wrong CRC
    junk = b"\x05\x11\x00" + b"\x07" * 100 + b"\x00" + wire.cobs.encode(bytes(raw)) + b"\x00"
    device = scripted(HelloReply(1, 0, 1, "1.0.0"), junk=junk)
    link = SerialLink(device.path)
    link.open()
    try:
        first = link.latest().count
        received = link.next_telemetry(after=first + 20, timeout_s=HANG_S)
        counters = link.counters()
    finally:
        link.close()
    assert received.telemetry.plunger == (600, 600) and not link.monitor.lost
    assert counters["cobs"] >= 20 and counters["oversize"] >= 20 and counters["crc"] >= 20


# ---- a real emulator process, stopped and killed ---------------------------------------------


def _first_reading(rig):
    clock = MonotonicClock()
    deadline = clock.now() + HANG_S
    while (reading := rig.read()) is None:
        assert clock.now() < deadline, f"no reading within {HANG_S:g} s (link lost: {rig.link_lost_reason})"
        clock.sleep_until(clock.now() + 0.005)
    return reading


def test_a_frozen_device_is_a_lost_link_until_the_user_reconnects(emulator_process):
    process, path = emulator_process
    rig = SerialRig(path, true_calibration())  # the tests' long link timeout until the device freezes
    rig.start()
    try:
        _first_reading(rig)
        rig.link.monitor.timeout_s = PRODUCT_LINK_TIMEOUT_S  # the product's own, for the freeze
        os.kill(process.pid, signal.SIGSTOP)
        try:
            assert rig.link_lost_event.wait(HANG_S)
        finally:
            os.kill(process.pid, signal.SIGCONT)
        assert rig.link_lost and rig.link_lost_reason.startswith("no telemetry for")
        monitor = rig.link.monitor
        assert monitor.lost_at_s - monitor.last_heard_s > 0.1  # it waited the whole timeout
        clock, heard = MonotonicClock(), rig.link.latest().count
        deadline = clock.now() + HANG_S
        while rig.link.latest().count < heard + 5:  # the device talks again...
            assert clock.now() < deadline, f"the emulator did not talk again after SIGCONT ({heard} frames)"
            clock.sleep_until(clock.now() + 0.01)
        assert all(rig.read() is None for _ in range(20)) and rig.link_lost  # ...but the link stays lost
        rig.write(RigCommand(duty=(0.5, 0.5)))  # ignored, no exception
        rig.reconnect()  # only on the user's word
        assert not rig.link_lost and _first_reading(rig) is not None
    finally:
        rig.close()


def test_a_killed_device_is_noticed_and_reads_none_forever(emulator_process):
    process, path = emulator_process
    rig = SerialRig(path, true_calibration())  # the tests' long link timeout until the device is killed
    rig.start()
    try:
        drive(rig, RigCommand(duty=(0.2, 0.2)), 0.1)
        rig.link.monitor.timeout_s = PRODUCT_LINK_TIMEOUT_S  # the product's own, for the kill
        process.kill()
        process.wait(timeout=10)
        assert rig.link_lost_event.wait(HANG_S)
        assert "went away" in rig.link_lost_reason or "no telemetry" in rig.link_lost_reason
        assert all(rig.read() is None for _ in range(20))
        rig.write(RigCommand(duty=(0.5, 0.5)))
        rig.stop()
        rig.stop()
        with pytest.raises(RigError, match="cannot open"):
            rig.reconnect()
    finally:
        rig.close()
