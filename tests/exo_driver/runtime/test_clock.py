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


class OversleepingWall(FakeWall):
    """A host whose sleeps wake `oversleep_s` late; each look at the clock costs a microsecond, so
    `looks` counts the spin."""

    def __init__(self, oversleep_s):
        super().__init__()
        self.oversleep_s, self.looks = oversleep_s, 0

    def monotonic(self):
        self.looks += 1
        self.now += 1e-6
        return self.now

    def sleep(self, seconds):
        self.slept.append(seconds)
        self.now += seconds + self.oversleep_s


@pytest.fixture
def oversleeping(monkeypatch):
    fake = OversleepingWall(0.0002)
    monkeypatch.setattr(clock_module.time, "monotonic", fake.monotonic)
    monkeypatch.setattr(clock_module.time, "sleep", fake.sleep)
    return fake


def ticks(pacer, wall, n, period=0.01):
    """Lateness of `n` 100 Hz wake-ups, and the spin (looks at the clock) of the last."""
    start, late = wall.now + period, []
    for k in range(n):
        wall.looks = 0
        woke = pacer.wait_until(start + k * period)
        late.append(woke - (start + k * period))
    return late, wall.looks


def test_the_pacer_never_wakes_early_and_spins_little_once_it_has_seen_the_hosts_oversleep(oversleeping):
    """The fixed 1 ms spin cost a tenth of a core at 100 Hz; the window follows the host's 0.2 ms."""
    pacer = clock_module.WallPacer()
    late, looks = ticks(pacer, oversleeping, 1000)
    assert min(late) >= 0 and max(late) < 5e-6  # on time: the window covers the oversleep
    assert pacer.window_s == pytest.approx(clock_module.SPIN_MARGIN * 0.0002, rel=0.05)
    assert looks * 1e-6 < 0.0002  # the last tick spun for what the oversleep left, not for 1 ms


def test_a_longer_oversleep_widens_the_window_at_once_and_it_shrinks_back_slowly(oversleeping):
    pacer = clock_module.WallPacer()
    ticks(pacer, oversleeping, 1000)
    oversleeping.oversleep_s = 0.0006  # a busier host
    late, _ = ticks(pacer, oversleeping, 2)
    assert late[0] > 0 and max(late[1:]) < 5e-6  # one tick late, by what the narrower window missed
    assert pacer.window_s == pytest.approx(clock_module.SPIN_MARGIN * 0.0006, rel=0.05)
    oversleeping.oversleep_s = 0.0  # quiet again: the window comes down a little each tick, to its least
    ticks(pacer, oversleeping, 1000)
    assert pacer.window_s == pytest.approx(clock_module.SPIN_LEAST_S)


def test_a_pause_of_the_host_is_never_spun_for_more_than_the_most(oversleeping):
    pacer = clock_module.WallPacer()
    oversleeping.oversleep_s = 0.02  # a stalled host: the tick is late whatever the pacing
    ticks(pacer, oversleeping, 3)
    assert pacer.window_s == clock_module.SPIN_MOST_S
