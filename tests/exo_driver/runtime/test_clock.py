"""ScaledClock: session time at `speed` times the wall clock (tested on a fake wall clock: no sleeping)."""

import pytest

from exo_driver.runtime import clock as clock_module
from exo_driver.runtime.clock import ScaledClock


class FakeWall:
    """time.monotonic and time.sleep that move only when slept."""

    def __init__(self):
        self.now = 100.0
        self.slept = []

    def monotonic(self):
        self.now += 1e-4  # every look at the clock costs a little, so a spin ends
        return self.now

    def sleep(self, seconds):
        self.slept.append(seconds)
        self.now += seconds


@pytest.fixture
def wall(monkeypatch):
    fake = FakeWall()
    monkeypatch.setattr(clock_module.time, "monotonic", fake.monotonic)
    monkeypatch.setattr(clock_module.time, "sleep", fake.sleep)
    return fake


@pytest.mark.parametrize("speed", [1.0, 4.0, 50.0])
def test_a_sleep_to_a_session_deadline_takes_deadline_over_speed_of_wall_time(wall, speed):
    clock = ScaledClock(speed)
    started = wall.now
    clock.sleep_until(10.0)
    assert wall.now - started == pytest.approx(10.0 / speed, abs=1e-3)
    assert clock.now() == 10.0


def test_a_deadline_already_passed_returns_at_once(wall):
    clock = ScaledClock(10.0)
    clock.sleep_until(5.0)
    wall.slept.clear()
    clock.sleep_until(1.0)
    assert wall.slept == []


@pytest.mark.parametrize("speed", [0.0, -1.0, float("inf"), float("nan")])
def test_a_speed_that_is_not_a_positive_finite_number_is_refused(speed):
    with pytest.raises(ValueError, match="clock speed"):
        ScaledClock(speed)


def test_session_time_moves_only_in_sleeps_so_a_stalled_host_causes_no_jump(wall):
    clock = ScaledClock(10.0)
    clock.sleep_until(1.0)
    wall.now += 0.5  # the host stalls half a wall second: five session seconds at this speed
    assert clock.now() == 1.0
    clock.sleep_until(1.01)
    assert clock.now() == 1.01
    started = wall.now
    clock.sleep_until(2.01)  # and the pace goes on from there: one session second is 0.1 s of wall time
    assert wall.now - started == pytest.approx(0.1, abs=1e-3)
