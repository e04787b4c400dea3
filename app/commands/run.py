"""`exo-session run`: one therapy session on a rig, from the command line."""

from __future__ import annotations

import argparse
import csv
import json
import signal
import sys
import threading
from contextlib import contextmanager
from pathlib import Path

from app import exit_codes
from app.arguments import UsageError
from app.output import check_output_path, write_text_output
from app.printable import printable
from app.progress import progress_bar
from exo_driver.real_rig.calibration import CalibrationError
from exo_driver.real_rig.serial_link import RigError
from exo_driver.runtime.clock import MonotonicClock, SyntheticClock
from exo_driver.runtime.executor import Executor, SessionOutcome, SessionRefused
from exo_driver.runtime.session_builder import build_executor
from exo_driver.sim.faults import FaultSpecError, parse_fault
from exo_driver.sim.simulated_finger import PATIENTS, SimulatedFinger
from protocols import Protocol, ProtocolError, resolve_protocol
from protocols.atomic_write import OutputError
from protocols.models import planned_duration_s
from protocols.records import JOINTS, SafetyEvent, Sample, SessionStatus, why_not_reached


def run(args: argparse.Namespace) -> int:
    protocol = _protocol(args.protocol)
    if args.samples:  # refused now, before anything moves, rather than after the session
        check_output_path(args.samples, "--samples", getattr(args, "db", None))
    with _one_session_at_a_time(args):  # held until the session is recorded and said
        return _run(args, protocol)


def _one_session_at_a_time(args: argparse.Namespace):
    """The patient's and the rig's lock (app/session_lock.py), before the rig is made or the record
    written; another session holding one is bad input, its one line naming that session."""
    from app.session_lock import SessionRunning, take_session_lock
    from db.engine import database_url, parse_record_url

    record = database_url(getattr(args, "db", None)) if args.patient else None
    if record is not None:
        parse_record_url(record)  # a URL no record can be at is refused before its lock is named after it
    try:
        return take_session_lock(record, args.patient, args.rig, "exo-session run")
    except SessionRunning as running:
        raise UsageError(f"exo-session run: not started: {running}") from None


def _run(args: argparse.Namespace, protocol: Protocol) -> int:
    clock, rig = _rig(args, protocol)
    collector = Collector(keep_samples=args.samples is not None)
    try:
        executor = build_executor(protocol, rig, clock, args.controller, sinks=[collector])
    except SessionRefused as error:
        raise UsageError(f"exo-session run: {protocol.name}: not started: {error}") from None
    recorder = _recorder(args, protocol) if args.patient else None
    if recorder is not None:
        executor.sinks.append(recorder)
    try:
        outcome = run_with_progress(executor, shown=not args.json)
    except (RigError, CalibrationError) as error:
        print(printable(f"exo-session run: {error}"), file=sys.stderr)  # the rig could not be used: nothing moved
        return exit_codes.RUNTIME_FAILURE
    if recorder is not None:  # a crash before here leaves the session for the next start to mark interrupted
        args.session_id = recorder.finish(outcome.status, outcome.step_results)
    record_kept = _say_what_the_record_lacks(recorder)  # before the summary: a closed pipe must not hide it
    samples_written = _save_samples(collector.samples, args.samples) if args.samples else exit_codes.OK
    summary = summary_json(protocol, args, outcome)
    if args.json:
        json.dump(summary, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(format_summary(summary))
    return exit_codes.SAFETY_TRIP if outcome.status is SessionStatus.TRIPPED else samples_written or record_kept


def _say_what_the_record_lacks(recorder) -> int:
    """One line for each part of the session the record does not hold (kept for later, or lost);
    exit code 1 if a part is lost, else 0: a session kept in a spool file is not a failure."""
    shortfalls = recorder.shortfalls if recorder is not None else []
    for shortfall in shortfalls:
        print(printable(f"exo-session run: {shortfall.line()}"), file=sys.stderr)
    return exit_codes.RUNTIME_FAILURE if any(s.lost for s in shortfalls) else exit_codes.OK


def _rig(args: argparse.Namespace, protocol: Protocol):
    """The simulated finger, or the real rig on a serial port (its options are simulation-only)."""
    if args.rig == "sim":
        try:
            faults = tuple(parse_fault(spec) for spec in args.fault)
        except FaultSpecError as error:
            raise UsageError(f"exo-session run: argument --fault: {error}") from None
        planned_s = planned_duration_s(protocol)
        for fault in faults:  # one after the session's end would never fire, without a word
            if fault.at_s > planned_s:
                raise UsageError(
                    f"exo-session run: argument --fault: {fault} is after the end of {protocol.name}, "
                    f"planned to last {planned_s:g} s; give a time from 0 to {planned_s:g}"
                )
        clock = SyntheticClock() if args.fast else MonotonicClock()
        return clock, SimulatedFinger(clock, PATIENTS[args.finger], faults=faults, seed=args.seed)
    simulation_only = [
        name
        for name, given in (("--fast", args.fast), ("--fault", args.fault), ("--finger", args.finger != "typical"))
        if given
    ]
    if simulation_only:
        raise UsageError(f"exo-session run: {', '.join(simulation_only)}: for the simulated finger only (--rig sim)")
    from app.paths import data_dir
    from exo_driver.real_rig.calibration import CalibrationStore
    from exo_driver.real_rig.serial_rig import SerialRig  # the serial stack only when a rig is asked for

    return MonotonicClock(), SerialRig(args.rig, CalibrationStore(data_dir()))


def _recorder(args: argparse.Namespace, protocol: Protocol):
    """Open the record before anything moves: an unknown patient or database, or no signed
    prescription of this protocol in force, stops us here."""
    from app.record_options import open_record
    from app.session_recording import open_recorder
    from db.prescriptions import NotPrescribedError, PrescriptionRefused

    try:
        return open_recorder(open_record(args), args.patient, protocol, args.rig, args.controller)
    except (PrescriptionRefused, NotPrescribedError) as error:
        raise UsageError(f"exo-session run: {error}") from None


def _protocol(name_or_path: str) -> Protocol:
    try:
        return resolve_protocol(name_or_path)
    except ProtocolError as error:
        raise UsageError(str(error)) from None


class Collector:
    """Keeps the session in memory for the summary and the CSV (the loop only appends)."""

    def __init__(self, keep_samples: bool) -> None:
        self.keep_samples = keep_samples
        self.samples: list[Sample] = []
        self.events: list[SafetyEvent] = []

    def sample(self, sample: Sample) -> None:
        if self.keep_samples:
            self.samples.append(sample)

    def event(self, event: SafetyEvent) -> None:
        self.events.append(event)


def run_with_progress(executor: Executor, shown: bool = True) -> SessionOutcome:
    """Run the loop in its own thread; this thread updates the progress bar (unless not `shown`).
    Ctrl-C, SIGTERM and SIGHUP are the STOP button meanwhile: the session stops, releases and
    ends as it would."""
    from app.loop_tuning import loop_priority, tune_for_the_control_loop

    tune_for_the_control_loop()  # a full collection over the plan held the GIL ~100 ms: an overrun on a real rig
    result: list[SessionOutcome] = []
    failure: list[BaseException] = []

    def target() -> None:
        try:
            with loop_priority(executor.clock) as refused:
                if refused:
                    print(printable(f"exo-session: note: {refused}"), file=sys.stderr)
                result.append(executor.run())
        except BaseException as error:  # re-raised below, in the caller's thread
            failure.append(error)

    loop = threading.Thread(target=target, name="exo-control-loop", daemon=True)
    with signals_stop(executor), progress_bar(shown=shown) as show:
        loop.start()
        while loop.is_alive():
            loop.join(0.2)
            show(executor.progress, 1, note=_session_time(executor))
    if failure:
        raise failure[0]
    return result[0]


#: The signals that stop a running session as the STOP button does (the terminal's Ctrl-C, a
#: service manager's SIGTERM, a closed terminal's SIGHUP), instead of killing the program mid-move.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@contextmanager
def signals_stop(executor: Executor):
    """While the session runs, each of STOP_SIGNALS asks the executor to stop; the loop then
    releases the finger and ends the session, and the command reports it as usual."""
    if threading.current_thread() is not threading.main_thread():  # only the main thread may set handlers
        yield
        return

    def stop(number: int, frame) -> None:
        name = signal.Signals(number).name
        executor.stop(
            message="Stopped at the user's request (Ctrl-C)." if number == signal.SIGINT else f"Stopped by {name}."
        )

    previous = {number: signal.signal(number, stop) for number in STOP_SIGNALS}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)


def _session_time(executor: Executor) -> str:
    latest = executor.latest
    return f"{latest.t_s:6.1f} s" if latest else ""


def _save_samples(samples: list[Sample], path: Path) -> int:
    """Write the samples file, or say in one line that it was not written; the summary follows either way."""
    try:
        write_samples(samples, path)
    except OutputError as error:
        print(printable(f"exo-session run: {error}; the samples file was not written"), file=sys.stderr)
        return exit_codes.BAD_INPUT if error.bad_input else exit_codes.RUNTIME_FAILURE
    return exit_codes.OK


def write_samples(samples: list[Sample], path: Path) -> None:
    header = ["t_s", *(f"{j}_deg" for j in JOINTS), *(f"{j}_target_deg" for j in JOINTS), "u_proximal", "u_distal"]
    simulated = any(s.true_deg is not None for s in samples)
    if simulated:
        header += [f"true_{j}_deg" for j in JOINTS]

    def write(out) -> None:
        writer = csv.writer(out)
        writer.writerow(header)
        for s in samples:
            row = [
                f"{s.t_s:.2f}",
                *(f"{v:.3f}" for v in s.measured_deg),
                *(f"{v:.3f}" for v in s.target_deg),
                *(f"{v:.4f}" for v in s.effort),
            ]
            if simulated:
                row += [f"{v:.3f}" for v in (s.true_deg or (float("nan"),) * 3)]
            writer.writerow(row)

    write_text_output(path, write, "--samples", private=True)  # a hand's movements: a patient's, maybe


def summary_json(protocol: Protocol, args: argparse.Namespace, outcome: SessionOutcome) -> dict:
    return {
        "protocol": {"name": protocol.name, "version": protocol.version},
        "rig": args.rig,
        "controller": args.controller,
        "seed": args.seed,
        "finger": args.finger,
        "faults": list(args.fault),
        "status": outcome.status.value,
        "patient": args.patient,
        "session_id": getattr(args, "session_id", None),
        "trip_reason": outcome.trip_reason,
        "duration_s": round(outcome.duration_s, 2),
        "steps": [
            {
                "repetition": r.repetition + 1,
                "step": r.step + 1,
                "pose": r.pose,
                "target_deg": dict(zip(JOINTS, r.target_deg, strict=True)),
                "held_deg": _per_joint(r.held_deg),
                "error_deg": _per_joint(r.error_deg),
                "past_target_deg": _per_joint(r.past_target_deg),
                "reached": r.reached,
                "not_reached": why_not_reached(r, protocol.overshoot_tolerance_deg) or None,
                "time_to_reach_s": r.time_to_reach_s,
                "max_overshoot_deg": r.max_overshoot_deg,
                "mean_error_deg": None if r.mean_error_deg != r.mean_error_deg else r.mean_error_deg,
            }
            for r in outcome.step_results
        ],
        "events": [
            {
                "t_s": round(e.t_s, 2),
                "reason": e.reason,
                "action": e.action.value,
                "message": e.message,
                "channel": e.channel,
                "joint": e.joint,
                "values": {k: round(v, 4) for k, v in e.values.items()},
            }
            for e in outcome.events
        ],
    }


def _per_joint(values: tuple[float, float, float] | None) -> dict[str, float] | None:
    return None if values is None else {j: round(v, 2) for j, v in zip(JOINTS, values, strict=True)}


def format_summary(summary: dict) -> str:
    lines = [
        f"{summary['protocol']['name']} v{summary['protocol']['version']} on {printable(summary['rig'])}: "
        f"{summary['status']} after {summary['duration_s']:.1f} s"
    ]
    if summary["session_id"] is not None:
        lines.append(f"recorded for patient {summary['patient']} as session {summary['session_id']}")
    steps = summary["steps"]
    if steps:
        reached = sum(s["reached"] for s in steps)
        lines.append(f"poses reached: {reached} of {len(steps)}")
        lines.append(
            "angles in degrees, mcp/pip/dip: held is the median over the hold, past the furthest past the target"
        )
        lines.append(f"{'rep':>3}  {'pose':<14}{'target':>10}{'held':>10}{'past':>10}  {'reached':<8}{'in s':>5}")
        for s in steps:
            t = "—" if s["time_to_reach_s"] is None else f"{s['time_to_reach_s']:.1f}"
            lines.append(
                f"{s['repetition']:>3}  {s['pose']:<14}{_triple(s['target_deg']):>10}{_triple(s['held_deg']):>10}"
                f"{_triple(s['past_target_deg']):>10}  {'yes' if s['reached'] else 'NO':<8}{t:>5}"
            )
            if s["not_reached"]:
                lines.append(f"{'':>5}{s['not_reached']}")
    if summary["events"]:
        lines.append("safety events:")
        for e in summary["events"]:
            lines.append(f"  {e['t_s']:7.2f} s  {e['action']:<8}{e['reason']:<20}{e['message']}")
    return "\n".join(lines)


def _triple(values: dict[str, float] | None) -> str:
    return "—" if values is None else "/".join(str(round(v)) for v in values.values())
