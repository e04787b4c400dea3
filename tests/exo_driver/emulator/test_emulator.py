"""The emulated device on a synthetic clock: its firmware protects the finger on its own."""

import threading

import pytest

from exo_driver.emulator import pty_device as emulator
from exo_driver.emulator.emulated_firmware import FW_MAX_PRESSURE_COUNTS, RELEASE_DUTY
from exo_driver.emulator.pty_device import TICK_US, EmulatedDevice, SensorCharacteristics
from exo_driver.real_rig import wire
from exo_driver.real_rig.wire import Command, FrameDecoder, Hello, ReadFactoryCalibration, Release, Status, encode_frame
from exo_driver.runtime.rig_interface import RigReading
from tests.standin_finger import StandInFinger


class Host:
    """Plays the host on the device's own timeline: frames in, everything it sends decoded."""

    def __init__(self, seed: int = 1, factory_calibration: bool = True) -> None:
        self.finger = StandInFinger()
        self.device = EmulatedDevice(self.finger, seed, factory_calibration)
        self.device.start()
        self.decoder = FrameDecoder("host")
        self.seq = 0
        self.now_us = 0
        self.telemetry: list[wire.Telemetry] = []
        self.faults: list[wire.Fault] = []
        self.factory: list[wire.FactoryCalibration] = []

    def send(self, message) -> int:
        self.seq += 1
        self.device.receive(encode_frame(message, self.seq), self.now_us)
        return self.seq

    def tick(self) -> None:
        self.now_us += TICK_US
        for _, message in self.decoder.feed(self.device.tick(self.now_us)):
            if isinstance(message, wire.Telemetry):
                self.telemetry.append(message)
            elif isinstance(message, wire.Fault):
                self.faults.append(message)
            elif isinstance(message, wire.FactoryCalibration):
                self.factory.append(message)

    def run(self, seconds: float, command=None) -> None:
        for _ in range(round(seconds * 1e6 / TICK_US)):
            if command is not None:
                self.send(command)
            self.tick()


def test_motors_stop_within_100_ms_of_the_last_command():
    host = Host()
    host.send(Hello())
    host.run(0.5, Command((6000, 6000)))
    last_seq = host.seq
    host.run(0.3)
    seen = [t for t in host.telemetry if t.last_command_seq == last_seq]
    last_command_us = seen[0].device_time_us  # the tick at which the device took the last command
    stopped = next(t for t in seen if t.applied_duty == (0, 0))
    assert stopped.status & Status.WATCHDOG
    assert 0 < stopped.device_time_us - last_command_us <= 100_000
    running = [t for t in seen if t.device_time_us - last_command_us <= 80_000]
    assert all(t.applied_duty == (6000, 6000) for t in running)  # not stopped early either
    assert [f.code for f in host.faults] == [wire.FaultCode.WATCHDOG]
    piston = list(host.finger.piston_m)
    host.run(0.2)
    assert host.finger.piston_m == pytest.approx(piston, abs=1e-6)  # the pump has really stopped


def test_the_pressure_limit_holds_whatever_the_host_commands():
    host = Host()
    host.send(Hello())
    host.run(8.0, Command((10000, 10000)))
    last = host.telemetry[-1]
    assert last.applied_duty == (0, 0) and last.status & Status.PRESSURE_LIMIT_PROXIMAL
    # At most the rise of a few ticks of the stand-in's lag (30 kPa/mm at 10 mm/s is 33 counts a tick).
    assert all(t.pressure[0] < FW_MAX_PRESSURE_COUNTS + 100 for t in host.telemetry)
    assert {f.code for f in host.faults} == {wire.FaultCode.PRESSURE_LIMIT}


def test_release_retracts_to_the_touch_point_by_itself():
    host = Host()
    host.send(Hello())
    host.run(1.5, Command((8000, 8000)))
    assert min(host.finger.pressure_pa) > 20e3
    host.send(Release())
    host.run(4.0)
    last = host.telemetry[-1]
    assert last.status & Status.RELEASED and not last.status & Status.RELEASING
    assert any(t.applied_duty == (-RELEASE_DUTY, -RELEASE_DUTY) for t in host.telemetry)
    assert max(host.finger.pressure_pa) < 300  # unpressured: the touch sensors read unloaded
    assert min(last.touch) >= 901


def test_a_silent_host_gets_its_finger_released_after_a_second():
    host = Host()
    host.send(Hello())
    host.run(1.0, Command((8000, 8000)))  # the last command arrives at 0.99 s
    host.run(0.98)
    assert not host.telemetry[-1].status & Status.RELEASING  # 0.99 s of silence: not yet
    host.run(5.0)  # the release retracts slowly (about 1 mm/s beyond friction)
    assert any(t.status & Status.RELEASING for t in host.telemetry)
    assert wire.FaultCode.LINK_LOSS in [f.code for f in host.faults]
    assert max(host.finger.pressure_pa) < 300


def test_raw_counts_follow_each_devices_own_gain_and_offset():
    reading = RigReading(0.0, (30.0, 60.0, 0.0), (0.002, 0.004), (10e3, 20e3))
    a, b = SensorCharacteristics.seeded(1), SensorCharacteristics.seeded(2)
    assert a == SensorCharacteristics.seeded(1) and a != b
    quiet = SensorCharacteristics(**{**a.__dict__, "noise_counts": 0.0})
    counts = quiet.inputs(reading, __import__("random").Random(0))
    assert counts.plunger[1] == round(a.plunger_counts_at_touch[1] + a.plunger_counts_per_m[1] * 0.004)
    assert counts.pressure[0] == round(a.pressure_counts_at_zero[0] + a.pressure_counts_per_pa[0] * 10e3)
    assert counts.flex[1] == round(a.flex_counts_straight[1] + a.flex_counts_per_deg[1] * 60.0)
    assert counts.touch == (300, 300)  # loaded


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_the_device_keeps_its_sensors_true_calibration_as_its_factory_calibration(seed):
    from exo_driver.real_rig.factory_calibration import factory_calibration
    from tests.emulated_rigs import true_calibration

    host = Host(seed)
    host.send(Hello())
    host.send(ReadFactoryCalibration())
    host.tick()
    (answer,) = host.factory
    truth = true_calibration(seed)
    kept = factory_calibration(answer, truth.device_id)
    assert kept.calibrated_at == emulator.FACTORY_CALIBRATED_AT
    for group in ("joint_deg", "piston_m", "pressure_pa"):  # to the record's resolution
        for m, t in zip(getattr(kept, group), getattr(truth, group), strict=True):
            assert m.counts_at_zero == pytest.approx(t.counts_at_zero, abs=1 / 32)
            assert m.per_count == pytest.approx(t.per_count, rel=2e-5)


def test_a_blank_device_keeps_no_factory_calibration():
    host = Host(factory_calibration=False)
    host.send(Hello())
    host.send(ReadFactoryCalibration())
    host.tick()
    assert [a.stored for a in host.factory] == [False]
    assert host.device.firmware.capabilities & wire.Capability.FACTORY_CALIBRATION  # it can keep one


def test_nothing_moves_without_a_handshake():
    host = Host()
    host.run(0.5, Command((8000, 8000)))
    assert host.telemetry == [] and host.finger.piston_m == [0.0, 0.0]


def test_the_drive_stage_matches_the_c_law_and_the_hosts_si_law():
    from exo_driver.emulator.emulated_firmware import drive_duty
    from exo_driver.model.pump import PumpParameters, load_aware_duty

    assert [
        drive_duty(d, p)
        for d, p in [
            (0, 2000),
            (49, 2000),
            (1000, 2000),
            (6000, 0),
            (-1000, 110),
            (-1000, 1110),
            (-1000, 4000),
            (-9000, 110),
        ]
    ] == [0, 0, 6300, 10000, -6300, -(1000 + 5300 - 1208), -1601, -10000]
    params = PumpParameters()
    for duty, counts in [(-1000, 1110), (-2000, 2500), (3000, 900)]:
        si = load_aware_duty(duty / 10000, (counts - 110) * 90.0, params)
        assert drive_duty(duty, counts) / 10000 == pytest.approx(si, abs=2e-3)  # the same law, integer-rounded


def test_a_tick_after_the_emulator_was_paused_is_stamped_when_it_sampled(monkeypatch):
    """A pause of the emulator's process (a busy machine) while it waits for its next tick: the
    frame it sends then must carry the time its sensors were read, or the host sees the finger
    cover the paused time's motion in a shorter stretch of device time (a false speed trip).

    On a synthetic clock that only its waits move (the pause among them), so that what is
    checked is the stamping, not how long this machine takes between two looks at the clock."""
    clock = {"s": 1000.0, "pause_next_wait": False}
    monkeypatch.setattr(emulator.time, "monotonic", lambda: clock["s"])
    stamped: list[tuple[int, float]] = []  # (the frame's device time, the clock when it sampled)

    class PausedInItsWait(threading.Event):
        def wait(self, timeout=None):
            if self.is_set():
                return True
            clock["s"] += timeout or 0.0  # it slept as long as it asked...
            if clock["pause_next_wait"]:
                clock["s"] += 0.040  # ...and the process stood still 40 ms longer
                clock["pause_next_wait"] = False
            return False

    stop = PausedInItsWait()

    class Recording:
        def receive(self, data: bytes, now_us: int) -> None:
            pass

        def tick(self, now_us: int) -> bytes:
            stamped.append((now_us, emulator.time.monotonic()))
            clock["pause_next_wait"] = len(stamped) == 10
            if len(stamped) == 20:
                stop.set()
            return b""

    pty = emulator.PtyEmulator(Recording())  # type: ignore[arg-type]
    try:
        pty.serve(stop)
    finally:
        pty.close()
    offsets = [sampled - now_us / 1e6 for now_us, sampled in stamped]
    assert max(offsets) - min(offsets) < 1e-6  # every frame's stamp is its sampling time (to the µs)
    assert stamped[10][0] - stamped[9][0] >= 40_000  # the pause shows as device time passing
