"""Whole sessions do what they did before the loop was made faster, on any machine.

The executor, supervisor, controllers and simulated finger were rewritten for speed (issue 18)
with the promise that nothing a session does changes. Each case below is held to a reference
recorded from the code of commit 465011a (before the rewrite; the references were written on a
machine where that code and today's agreed to the last bit):

- exactly, what is discrete: the status, the ticks, the trip reason, every event's reason,
  action, channel, joint and the words of its message, every step's repetition, index, pose and
  reached flag, and every tick's trajectory segment;
- within a stated tolerance, what is a float: every sample channel (tick by tick on at most 500
  evenly spaced ticks, and on every tick through its minimum, maximum, mean and mean step: a
  change of one tick between those rows shows there once it is larger than about the tolerance
  times the ticks, 0.01° for a 10 000-tick session), event times, values and the decimals in
  their messages (whole numbers in them exactly), and the step metrics.

A float's last bits depend on the CPU's vector paths, the BLAS kernels and the library
versions: between two x86-64 machines the same session differs by up to 1e-12° in the
finger's angles and 1e-7 Pa in the pump pressures. The tolerances (TOLERANCE) are a million
times above those and a million times below anything a person would see (1e-6° against the
encoder's 0.1° and a clinician's 1°; 1e-3 Pa against the 100 kPa pressures); each is
`atol + RTOL·|reference|`. A 1 % change of a controller gain moves the angles by tenths of a
degree: it fails (tested below).

A change meant to alter what sessions do rewrites the references, on purpose, and says why:

    .venv/bin/python tests/exo_driver/runtime/test_session_outcomes.py --write

Without `--write` it prints each case's comparison. The file imports nothing from tests/, so
it also runs against another tree (`git archive REV | tar -x -C /tmp/t; PYTHONPATH=/tmp/t …`).
"""

from __future__ import annotations

import json
import math
import re
import sys
import warnings
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from exo_driver.runtime import session_builder
from exo_driver.runtime.clock import SyntheticClock
from exo_driver.runtime.session_builder import build_executor
from exo_driver.sim.faults import parse_fault
from exo_driver.sim.simulated_finger import PATIENTS, SimulatedFinger
from protocols import resolve_protocol, validate_protocol
from protocols.records import SafetyAction

REFERENCE_DIR = Path(__file__).with_name("session_outcomes")
#: The discrete record and the scalar floats of every case, readable in a diff.
OUTCOMES_FILE = REFERENCE_DIR / "outcomes.json"
#: The sample channels of every case (compressed arrays), keyed by the case's slug.
TRACES_FILE = REFERENCE_DIR / "traces.npz"

#: The sample channels, in the order of the trace's columns, with each one's absolute
#: tolerance (its unit's): seconds, degrees, duty, metres, pascals; the segment is compared exactly.
CHANNELS: tuple[tuple[str, float], ...] = (
    ("t_s", 1e-9),
    *((f"target_deg.{j}", 1e-6) for j in ("mcp", "pip", "dip")),
    *((f"measured_deg.{j}", 1e-6) for j in ("mcp", "pip", "dip")),
    *((f"effort.{c}", 1e-9) for c in ("proximal", "distal")),
    *((f"piston_m.{c}", 1e-9) for c in ("proximal", "distal")),
    *((f"pressure_pa.{c}", 1e-3) for c in ("proximal", "distal")),
    ("segment", 0.0),
    *((f"true_deg.{j}", 1e-6) for j in ("mcp", "pip", "dip")),
)
#: Relative tolerance of every float, on top of its absolute one.
RTOL = 1e-9
#: Absolute tolerance of the floats outside the samples (event values, step metrics, times):
#: their units are degrees, seconds and pascals, all read as a person reads them.
SCALAR_ATOL = 1e-6
#: Most ticks compared one by one; the rest count through each channel's statistics.
TRACE_ROWS = 500

_NUMBER = re.compile(r"-?\d+(?:\.\d+)?")


def _protocol(repetitions: int = 2):
    data = resolve_protocol("tendon-glide-standard").model_dump(mode="json")
    data.update(repetitions=repetitions)
    return validate_protocol(data, "test")


class _Recorder:
    """A session sink that keeps every sample as a row and every event as plain data."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, ...]] = []
        self.events: list[dict] = []

    def sample(self, s) -> None:
        true = s.true_deg if s.true_deg is not None else (math.nan,) * 3
        self.rows.append(
            (s.t_s, *s.target_deg, *s.measured_deg, *s.effort, *s.piston_m, *s.pressure_pa, s.segment, *true)
        )

    def event(self, e) -> None:
        self.events.append(_plain(asdict(e)))


def _plain(value):
    """A value as JSON-ready data: enums by their value, tuples as lists."""
    if isinstance(value, SafetyAction):
        return value.value
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


def run_case(name: str) -> tuple[dict, np.ndarray]:
    """One case's session: (its discrete record and scalar floats, its samples as an array)."""
    controller, patient, seed, faults, end_on_trip, script = CASES[name]
    clock = SyntheticClock()
    rig = SimulatedFinger(clock, PATIENTS[patient], faults=tuple(parse_fault(f) for f in faults), seed=seed)
    recorder = _Recorder()
    executor = build_executor(_protocol(), rig, clock, controller, sinks=[recorder], end_on_trip=end_on_trip)
    if script is not None:
        executor.on_tick = lambda tick: script(executor, tick)
    outcome = executor.run()
    record = {
        "status": outcome.status.value,
        "ticks": outcome.ticks,
        "duration_s": outcome.duration_s,
        "trip_reason": outcome.trip_reason,
        "events": recorder.events,
        "steps": [_plain(asdict(r)) for r in outcome.step_results],
    }
    return record, np.array(recorder.rows, dtype=float).reshape(-1, len(CHANNELS))


def trace_summary(samples: np.ndarray) -> dict[str, np.ndarray]:
    """What is kept of a session's samples: at most TRACE_ROWS evenly spaced ticks, and each
    channel's minimum, maximum, mean and mean step over every tick (NaN where a sensor gave
    nothing is left out of those and counted)."""
    ticks = np.unique(np.linspace(0, len(samples) - 1, min(TRACE_ROWS, len(samples))).round().astype(int))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a channel NaN throughout has NaN statistics
        steps = np.abs(np.diff(samples, axis=0))
        stats = np.stack(
            [
                np.nanmin(samples, axis=0),
                np.nanmax(samples, axis=0),
                np.nanmean(samples, axis=0),
                np.nanmean(steps, axis=0) if len(steps) else np.zeros(len(CHANNELS)),
            ]
        )
    return {"ticks": ticks, "rows": samples[ticks], "stats": stats, "nan_counts": np.isnan(samples).sum(axis=0)}


def _close(actual: float, expected: float, atol: float) -> bool:
    if actual == expected:  # infinities too
        return True
    if math.isnan(expected) or math.isnan(actual):
        return math.isnan(expected) and math.isnan(actual)
    return abs(actual - expected) <= atol + RTOL * abs(expected)


def _compare_values(actual, expected, where: str, differences: list[str]) -> None:
    """Discrete values exactly, floats within SCALAR_ATOL + RTOL, messages by their words
    exactly and their numbers to within one unit of the last printed digit."""
    if isinstance(expected, dict) and isinstance(actual, dict):
        if sorted(actual) != sorted(expected):
            differences.append(f"{where}: fields {sorted(actual)} instead of {sorted(expected)}")
            return
        for key in expected:
            _compare_values(actual[key], expected[key], f"{where}.{key}", differences)
    elif isinstance(expected, list) and isinstance(actual, list):
        if len(actual) != len(expected):
            differences.append(f"{where}: {len(actual)} items instead of {len(expected)}")
            return
        for i, (a, e) in enumerate(zip(actual, expected, strict=True)):
            _compare_values(a, e, f"{where}[{i}]", differences)
    elif isinstance(expected, str) and isinstance(actual, str) and where.endswith(".message"):
        if _NUMBER.sub("#", actual) != _NUMBER.sub("#", expected):
            differences.append(f"{where}: {actual!r} instead of {expected!r}")
            return
        for a, e in zip(_NUMBER.findall(actual), _NUMBER.findall(expected), strict=True):
            decimals = e.partition(".")[2]  # a whole number (a count, a repetition) exactly
            if (a != e) if not decimals else not _close(float(a), float(e), 10.0 ** -len(decimals) + SCALAR_ATOL):
                differences.append(f"{where}: {actual!r} instead of {expected!r}")
    elif isinstance(expected, float) and isinstance(actual, int | float) and not isinstance(actual, bool):
        if not _close(float(actual), expected, SCALAR_ATOL):
            differences.append(f"{where}: {actual!r} instead of {expected!r}")
    elif type(actual) is not type(expected) or actual != expected:
        differences.append(f"{where}: {actual!r} instead of {expected!r}")


def _compare_traces(actual: dict[str, np.ndarray], expected: dict[str, np.ndarray], differences: list[str]) -> None:
    if not np.array_equal(actual["ticks"], expected["ticks"]):
        differences.append("samples: a different number of ticks")
        return
    if not np.array_equal(actual["nan_counts"], expected["nan_counts"]):
        differences.append(
            f"samples: NaN counts {actual['nan_counts'].tolist()} instead of {expected['nan_counts'].tolist()}"
        )
    atol = np.array([tolerance for _, tolerance in CHANNELS])
    for part, labels in (("rows", None), ("stats", ("minimum", "maximum", "mean", "mean step"))):
        got, want = actual[part], expected[part]
        bad = ~np.isclose(got, want, rtol=RTOL, atol=atol, equal_nan=True)
        for row, column in list(zip(*np.nonzero(bad), strict=True))[:5]:
            where = f"tick {expected['ticks'][row]}" if labels is None else labels[row]
            differences.append(
                f"samples: {CHANNELS[column][0]} {where}: {got[row, column]!r} instead of {want[row, column]!r}"
            )
        if bad.sum() > 5:
            differences.append(f"samples: {bad.sum() - 5} more {part} values differ")


def differences_from(record: dict, trace: dict[str, np.ndarray], expected_record: dict, expected_trace) -> list[str]:
    """Every way a session's outcome differs from its reference beyond the tolerances, in words."""
    differences: list[str] = []
    _compare_values(record, expected_record, "outcome", differences)
    _compare_traces(trace, expected_trace, differences)
    return differences


def load_references() -> tuple[dict[str, dict], dict[str, dict[str, np.ndarray]]]:
    records = json.loads(OUTCOMES_FILE.read_text())
    with np.load(TRACES_FILE) as arrays:
        traces = {
            name: {part: arrays[f"{_slug(name)}.{part}"] for part in ("ticks", "rows", "stats", "nan_counts")}
            for name in records
        }
    return records, traces


def write_references() -> None:
    records, arrays = {}, {}
    for name in CASES:
        record, samples = run_case(name)
        records[name] = record
        for part, values in trace_summary(samples).items():
            arrays[f"{_slug(name)}.{part}"] = values
        print(f"{name}: {record['status']}, {record['ticks']} ticks, {len(record['events'])} events", flush=True)
    REFERENCE_DIR.mkdir(exist_ok=True)
    OUTCOMES_FILE.write_text(json.dumps(records, indent=1) + "\n")
    np.savez_compressed(TRACES_FILE, **arrays)


def _pause_then_stop(executor, tick: int) -> None:
    """A person pauses for 2 s, resumes, then presses STOP and acknowledges it: the session redoes
    the repetition (end_on_trip off); later a stop that ends the session."""
    if tick == 300:
        executor.pause()
    elif tick == 500:
        executor.resume()
    elif tick == 2500:
        executor.stop()
    elif tick == 2600:
        executor.acknowledge()
    elif tick == 6000:
        executor.stop("terminal_lost", "The screen was lost.", end=True)


def _acknowledge_trips(executor, tick: int) -> None:
    """Every trip that can be cleared is acknowledged half a second later (end_on_trip off)."""
    action = executor.supervisor.action
    if action in (SafetyAction.HOLD, SafetyAction.RELEASE) and tick % 50 == 0:
        executor.acknowledge()


#: name -> (controller, patient, seed, faults, end_on_trip, on_tick script)
CASES = {
    "pi": ("pi", "typical", 1, (), True, None),
    "mrac": ("mrac", "typical", 1, (), True, None),
    "hybrid": ("hybrid", "typical", 1, (), True, None),
    "stiff": ("pi", "stiff", 4, (), True, None),
    "spastic": ("pi", "spastic", 3, (), True, None),
    "contracture": ("pi", "contracture", 5, (), True, None),
    "pause, stop, acknowledge, end": ("pi", "typical", 2, (), False, _pause_then_stop),
    "spasm, acknowledged": ("pi", "typical", 7, ("spasm@5:proximal", "spasm@30"), False, _acknowledge_trips),
    **{
        f"fault {fault}": ("pi", "typical", 7, (fault,), True, None)
        for fault in (
            "dropout@5",
            "stuck@5:distal",
            "spike@5",
            "sign-flip@5",
            "stall@5",
            "slip@5",
            "leak@5",
            "blocked@5",
            "spasm@5:proximal",
        )
    },
}


@pytest.fixture(scope="module")
def references():
    return load_references()


@pytest.mark.parametrize("name", list(CASES))
def test_a_session_does_what_it_did_before_the_loop_was_made_faster(name, references):
    records, traces = references
    record, samples = run_case(name)
    differences = differences_from(record, trace_summary(samples), records[name], traces[name])
    assert not differences, f"{name}: the session changed:\n" + "\n".join(differences)


def _perturbed(value, factor: float):
    if isinstance(value, float):
        return value * factor
    if isinstance(value, dict):
        return {k: _perturbed(v, factor) for k, v in value.items()}
    if isinstance(value, list):
        return [_perturbed(v, factor) for v in value]
    return value


@pytest.mark.parametrize("factor", [1 + 1e-12, 1 - 1e-12])
def test_the_comparison_holds_when_every_reference_float_moves_by_a_rounding(factor, references):
    """Every float of the references moved by a relative 1e-12 (far above a double's rounding,
    the size of what another CPU's vector paths change): the session still matches."""
    records, traces = references
    record, samples = run_case("pi")
    moved_trace = {k: v * factor if v.dtype.kind == "f" else v for k, v in traces["pi"].items()}
    assert moved_trace["rows"][1, 0] != traces["pi"]["rows"][1, 0]  # the perturbation took
    assert differences_from(record, trace_summary(samples), _perturbed(records["pi"], factor), moved_trace) == []


def test_the_comparison_fails_when_a_controller_gain_changes_by_one_percent(references, monkeypatch):
    records, traces = references
    monkeypatch.setattr(session_builder, "FINGER_PI_KP", session_builder.FINGER_PI_KP * 1.01)
    record, samples = run_case("pi")
    differences = differences_from(record, trace_summary(samples), records["pi"], traces["pi"])
    assert any(d.startswith("outcome.ticks:") for d in differences), differences  # its poses came later
    assert any(".max_overshoot_deg:" in d for d in differences), differences


def test_the_comparison_names_a_changed_event_and_step():
    """A reason, a reached flag or a message's words are discrete: any change is a difference."""
    record = {
        "events": [{"reason": "overshoot", "message": "PIP at 71.3° against 70.0°.", "values": {"deg": 71.3}}],
        "steps": [{"reached": True, "time_to_reach_s": None}],
    }
    same = json.loads(json.dumps(record))
    same["events"][0]["message"] = "PIP at 71.4° against 70.0°."  # a rounding at the printed digit
    assert _differences_of(same, record) == []
    counted = {"events": [{"message": "Repetition 2 of 3."}]}
    assert _differences_of({"events": [{"message": "Repetition 3 of 3."}]}, counted) != []  # a count exactly
    changed = json.loads(json.dumps(record))
    changed["events"][0]["reason"] = "hard_limit"
    changed["steps"][0]["reached"] = False
    changed["events"][0]["message"] = "PIP at 72.5° against 70.0°."
    assert _differences_of(changed, record) == [
        "outcome.events[0].reason: 'hard_limit' instead of 'overshoot'",
        "outcome.events[0].message: 'PIP at 72.5° against 70.0°.' instead of 'PIP at 71.3° against 70.0°.'",
        "outcome.steps[0].reached: False instead of True",
    ]


def _differences_of(actual: dict, expected: dict) -> list[str]:
    differences: list[str] = []
    _compare_values(actual, expected, "outcome", differences)
    return differences


if __name__ == "__main__":
    if sys.argv[1:] == ["--write"]:
        write_references()
        sys.exit(0)
    stored_records, stored_traces = load_references()
    failed = False
    for case in CASES:
        got_record, got_samples = run_case(case)
        found = differences_from(got_record, trace_summary(got_samples), stored_records[case], stored_traces[case])
        print(f"{case}: " + ("as before" if not found else "CHANGED\n  " + "\n  ".join(found)), flush=True)
        failed = failed or bool(found)
    sys.exit(1 if failed else 0)
