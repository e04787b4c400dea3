"""`python -m bench` (or `make bench`): run every benchmark, or those named on the command line;
exits 1 if any failed (a benchmark that checks what it measured returns nonzero when a check fails)."""

import sys

from bench import (
    cross_cpu_wake,
    export_memory,
    fuzz_wire,
    pacing,
    patient_app_start,
    pi_vs_simple_pid,
    record_year,
    serial_jitter,
    serial_session,
    session_speed,
    session_ui_deadlines,
    sim_batch,
    sim_vs_python_control,
    sync_load,
    therapist_tabs,
    trajectory_vs_scipy,
)

BENCHMARKS = {
    "sim": sim_vs_python_control.main,
    "sim-batch": sim_batch.main,  # the nine experiments' 30 trials, scalar and batch: about 90 s
    "pi": pi_vs_simple_pid.main,
    "trajectory": trajectory_vs_scipy.main,
    "session": session_speed.main,
    "record": record_year.main,
    "export-memory": lambda: export_memory.main([]),  # a year with its samples, each format: about 40 minutes
    "fuzz": lambda: fuzz_wire.main([]),
    "serial": lambda: serial_jitter.main([]),  # ten minutes at 100 Hz
    "serial-session": serial_session.main,  # the whole standard protocol over the emulator, about 11 minutes
    "app-start": patient_app_start.main,
    "therapist-tabs": therapist_tabs.main,  # the workspace's tab switch, our footer against Textual's
    "ui-deadlines": session_ui_deadlines.main,
    "pacing": lambda: pacing.main([]),  # the loop's wait for its tick, three ways, quiet and loaded: 6 minutes
    "cross-cpu-wake": lambda: cross_cpu_wake.main([]),  # is a late tick the machine's? three minutes
    "sync": lambda: sync_load.main([]),  # 200 devices push 600 sessions to two servers on PostgreSQL: about 4 minutes
}


def main(names: list[str]) -> int:
    """Run the benchmarks named (all if none); 1 if any of them failed (returned a nonzero status:
    a goal its run checks, such as the sync bench's consistency, not met), else 0."""
    names = names or list(BENCHMARKS)
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        sys.exit(f"bench: unknown benchmark {', '.join(unknown)}; choose from {', '.join(BENCHMARKS)}")
    failed = []
    for name in names:
        if BENCHMARKS[name]():
            failed.append(name)
        print()
    if failed:
        print(f"bench: {', '.join(failed)} failed", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
