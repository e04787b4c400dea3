"""What the app tests share: a clock the test paces, a demo record made once, the rig they drive."""

from __future__ import annotations

import math
import shutil
import threading
import time
from contextlib import asynccontextmanager
from datetime import UTC, datetime

from textual.widgets import Static

from exo_driver.sim.simulated_finger import PATIENTS, SimulatedFinger

#: The fixed "now" of every app test and snapshot: a Thursday morning in the demo's week.
NOW = datetime(2026, 1, 8, 7, 30, tzinfo=UTC)
SIZE = (100, 32)
#: A deadline for a paced step that never comes only if the loop has died (a hang, not a timing check).
HANG_S = 60.0
#: The clinicians of the clinic's record (conftest.clinic_template): an admin, and a colleague who is not one.
CLINICIAN, PASSPHRASE = "ot-jane", "correct horse battery"
COLLEAGUE, COLLEAGUE_PASSPHRASE = "ot-sam", "sam's own passphrase"


class PacedClock:
    """Synthetic time that the test lets run: the loop's sleep blocks until `run_to` allows it.

    So a test can stop a session at an exact session time, press a key, and let exactly one
    more tick run, with no wall-clock waiting and no race.
    """

    def __init__(self) -> None:
        self._now = 0.0
        self._allowed = 0.0
        #: The deadline the loop is blocked on: it has finished every tick before it.
        self._asleep_for = -math.inf
        self._condition = threading.Condition()
        #: Runs freely once this says so (e.g. once the app has asked the session to end as it closes).
        self.free_when = lambda: False

    def now(self) -> float:
        return self._now

    def sleep_until(self, deadline: float) -> None:
        with self._condition:
            self._asleep_for = deadline
            self._condition.notify_all()
            while not (deadline <= self._allowed + 1e-9 or self.free_when()):
                self._condition.wait(0.05)
            self._now = max(self._now, deadline)

    def run_to(self, t_s: float) -> None:
        """Let session time run to `t_s` and wait until the loop has done the tick at `t_s`.

        Done means asleep for a later deadline: waking at `t_s` is not enough, the tick's
        command may not be written yet.
        """
        with self._condition:
            self._allowed = max(self._allowed, t_s)
            self._condition.notify_all()
            reached = self._condition.wait_for(lambda: self._asleep_for > t_s + 1e-9, timeout=HANG_S)
        assert reached, f"the control loop did not reach {t_s} s"

    def release(self) -> None:
        """Let the session run freely to its end."""
        with self._condition:
            self._allowed = math.inf
            self._condition.notify_all()


class Rigs:
    """A rig factory that keeps the simulated fingers it made, so a test can look at the motors."""

    def __init__(self, faults=(), seed: int = 1) -> None:
        self.faults, self.seed, self.made = tuple(faults), seed, []

    def __call__(self, clock):
        rig = SimulatedFinger(clock, PATIENTS["typical"], faults=self.faults, seed=self.seed)
        self.made.append(rig)
        return rig


class SettableNow:
    """The apps' `now`, which a test moves on (an idle lock, a throttled login) without waiting."""

    def __init__(self, at: datetime = NOW) -> None:
        self.at = at

    def __call__(self) -> datetime:
        return self.at


async def log_in(pilot, clinician=CLINICIAN, passphrase=PASSPHRASE) -> None:
    """Type an ID and a passphrase in the therapist app's login and press Enter."""
    screen = pilot.app.screen
    screen.query_one("#clinician").value = clinician
    screen.query_one("#passphrase").value = passphrase
    screen.query_one("#passphrase").focus()
    await pilot.press("enter")
    await pilot.pause()


def copy_database(template, folder) -> str:
    target = folder / "record.db"
    shutil.copyfile(template, target)  # a new file, as a record is made: owner-only under the suite umask
    return f"sqlite:///{target}"


async def click(pilot, selector: str) -> None:
    """Click a widget as a user does, and make sure the click landed on it.

    A click is aimed at where the widget was last drawn; on a loaded machine a layout that is
    still settling (a status line that just grew) can put something else there for a moment.
    """
    for _ in range(50):
        await pilot.pause()
        if await pilot.click(selector):
            await pilot.pause()  # the press's handler runs from the message queue: let it finish before the test looks
            return
    raise AssertionError(f"a click never landed on {selector}")


async def export_finished(pilot) -> str:
    """The review's export status once its worker's last word has reached the screen: the worker
    posts it as a message, which a loaded machine may not have handled by the first pause."""
    await pilot.app.workers.wait_for_complete()
    deadline = time.monotonic() + HANG_S
    while (status := text_of(pilot.app, "#r-status")).startswith("Exporting"):
        assert time.monotonic() < deadline, f"the export's status never came: {status}"
        await pilot.pause(0.02)
    return status


def text_of(app, selector: str) -> str:
    return str(app.screen.query_one(selector, Static).content)


def terminal_lines(app) -> list[str]:
    """The terminal's rows as the person sees them now: what is drawn, cut where the screen ends
    (a widget laid out below the last row, or behind a docked one, is not in them)."""
    return [strip.text for strip in app.screen._compositor.render_strips()]


def screen_text(app) -> str:
    return "\n".join(str(w.content) for w in app.screen.query(Static) if w.display)


@asynccontextmanager
async def running(app, clock: PacedClock | None = None, size=SIZE):
    """`app.run_test` that lets a paced session go at the end, pass or fail, so the app can close."""
    async with app.run_test(size=size) as pilot:
        try:
            yield pilot
        finally:
            if clock is not None:
                clock.release()


async def stop_and_end(pilot, clock: PacedClock, at_s: float) -> None:
    """Run the session to `at_s`, press STOP, then E, and let it finish (release to rest, record)."""
    clock.run_to(at_s)
    await pilot.press("space")
    clock.run_to(at_s + 0.05)
    await pilot.press("e")
    clock.release()
    await pilot.app.workers.wait_for_complete()
    await pilot.pause()
