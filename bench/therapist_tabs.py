"""The therapist app's tab switch on the demo record: our footer against Textual's, in one process.

The app runs headless at 120 x 40, logged in as the demo clinician, on the workspace of the demo
patient; each round presses F2, F3, F4, F1 twice and times each press until the screen is idle.
The peer is the same app with Textual's Footer behaviour (rebuilt on every focus change); the
two alternate round by round. Goal: ours faster (no figure was set; 0.46 s a switch before).
"""

from __future__ import annotations

import asyncio
import statistics
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

from textual.widgets import Footer

from app.tui.components.footer import SteadyFooter
from app.tui.patient_data import DEMO_PATIENT, seed_demo
from app.tui.settings import AppSettings
from app.tui.therapist_app import make_therapist_app
from db.database import open_database
from db.demo import DEMO_CLINICIAN, DEMO_PASSPHRASE

ROUNDS = 4
KEYS = ("f2", "f3", "f4", "f1") * 2


async def _switch_times(engine, folder: Path) -> list[float]:
    app = make_therapist_app(AppSettings(timezone="Europe/Berlin"), engine=engine, export_dir=folder)
    times = []
    async with app.run_test(size=(120, 40)) as pilot:
        app.screen.query_one("#clinician").value = DEMO_CLINICIAN
        app.screen.query_one("#passphrase").value = DEMO_PASSPHRASE
        app.screen.query_one("#passphrase").focus()
        await pilot.press("enter")
        await app.workers.wait_for_complete()
        await pilot.pause()
        await pilot.press("f1")  # the caseload's highlighted patient, on the workspace
        await pilot.pause()
        for key in KEYS:
            start = time.perf_counter()
            await pilot.press(key)
            await pilot.pause()
            times.append(time.perf_counter() - start)
    return times


def main() -> None:
    ours = SteadyFooter.bindings_changed
    print("therapist app, a tab switch on the workspace (demo record, 120 x 40, headless)")
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        engine = open_database(f"sqlite:///{folder}/bench.db")
        seed_demo(engine, DEMO_PATIENT, datetime.now(UTC))
        measured: dict[str, list[float]] = {"ours": [], "Textual's footer": []}
        try:
            for _ in range(ROUNDS):
                for name, behaviour in (("ours", ours), ("Textual's footer", Footer.bindings_changed)):
                    SteadyFooter.bindings_changed = behaviour
                    measured[name] += asyncio.run(_switch_times(engine, folder))
        finally:
            SteadyFooter.bindings_changed = ours
        engine.dispose()
    ours_s, peer_s = (statistics.median(measured[n]) for n in measured)
    for name, values in measured.items():
        print(
            f"  {name:<18} median {statistics.median(values):.3f} s, slowest {max(values):.3f} s ({len(values)} switches)"
        )
    print(f"  ours {peer_s / ours_s:.2f}x faster (goal: faster: {'met' if ours_s < peer_s else 'NOT met'})")


if __name__ == "__main__":
    main()
