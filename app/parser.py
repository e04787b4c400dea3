"""The whole `exo-session` command line: one argparse tree, built the same way at every start.

Building it imports nothing heavy: each handler is named as "module:function" and imported
only when its command runs (app/cli.py), so the patient app and `--help` start fast. The few
choices and defaults whose home is a heavy module (scipy, SQLAlchemy) are restated here;
tests/app/test_parser.py keeps each equal to its source.

The patient app's options (used with no command) have dests of their own (`app_*`): given
with a command they would be silently lost to the command's options of the same name, so
app/cli.py refuses them there.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from app.arguments import (
    Parser,
    calendar_date,
    finite_number,
    input_file,
    local_time,
    output_file,
    output_folder,
    port_url,
    rig_url,
    whole_number,
)
from app.record_options import add_database_option, add_date_range_options, add_login_options
from app.server.addresses import listen_address, server_url

DESCRIPTION = (
    "Tendon-glide rehabilitation on a soft hand exoskeleton. With no COMMAND: the patient app "
    "(today's exercise, the session, history)."
)
SPEED_HELP = "simulation only: how many times faster than real time the simulated session runs (default 1)"
FAULT_HELP = "KIND@SECONDS[:CHANNEL]; KIND one of dropout, stuck, spike, sign-flip, slip, leak, blocked, stall, spasm"
PORT_HELP = "pyserial URL or device of the rig (default: the one mbed found on USB)"

# Restated from heavy modules (tests/app/test_parser.py checks each against its source).
CONTROLLERS = (
    "pi",
    "mrac",
    "hybrid",
)  # exo_driver.testbed.experiments.CONTROLLERS, exo_driver.runtime.session_builder.CONTROLLER_NAMES
SIGNALS = ("step", "ramp", "sine")  # exo_driver.testbed.experiments.SIGNALS
FINGERS = ("contracture", "spastic", "stiff", "typical")  # exo_driver.sim.simulated_finger.PATIENTS
EXPORT_FORMATS = ("csv", "json", "fhir", "report", "ics")  # db.export.FORMATS
HANDS = ("left", "right")  # db.store.HANDS
REPORT_KP, REPORT_KI = 2.35, 0.28  # exo_driver.controllers.pi
REPORT_AMPLITUDE = 0.2  # exo_driver.testbed.experiments.REPORT_AMPLITUDE

#: The patient app's options: (flag, dest). Refused with a command (app/cli.py).
APP_OPTIONS = (
    ("--rig", "app_rig"),
    ("--patient", "app_patient"),
    ("--demo", "app_demo"),
    ("--speed", "app_speed"),
    ("--fault", "app_faults"),
)
MAX_LOAD_N = 20.0
PLANT_GAIN_RANGE = (0.5, 2.0)


class PrintVersion(argparse.Action):
    """`--version`: the distribution's version (pyproject.toml, through importlib.metadata: the one
    every session records as its software_version) and the record schema this software writes; both
    imported only when asked, so building the parser stays light."""

    def __init__(self, option_strings: list[str], dest: str, help: str | None = None) -> None:
        super().__init__(option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        from db.database import HEAD_REVISION
        from db.recorder import software_version

        print(f"exo-session {software_version()} (record schema {HEAD_REVISION})")
        parser.exit()


def build_parser() -> Parser:
    parser = Parser(prog="exo-session", description=DESCRIPTION)
    parser.add_argument(
        "--version", action=PrintVersion, help="print the software's version and its record schema, then exit"
    )
    _app_options(parser)
    parser.set_defaults(handler="app.commands.patient_app_start:run_patient_app")
    commands = parser.add_subparsers(title="commands", metavar="COMMAND", dest="command")
    for add in (
        _sim,
        _protocol,
        _run,
        _safety,
        _patient,
        _assign,
        _history,
        _export,
        _db,
        _compare,
        _rig,
        _therapist,
        _clinician,
        _server,
        _device,
        _enrol,
        _sync,
    ):
        add(commands)
    return parser


def _actions(parser: argparse.ArgumentParser, title: str) -> argparse._SubParsersAction:
    """Sub-actions of a command; giving none is a usage error that names them (app/cli.py)."""
    actions = parser.add_subparsers(title=title, metavar="ACTION")
    parser.set_defaults(handler=None, action_choices=actions.choices, action_prog=parser.prog)
    return actions


def _app_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("patient app (no COMMAND)")
    group.add_argument(
        "--rig", dest="app_rig", choices=["sim"], help="the rig: sim, the simulated finger (the default)"
    )
    group.add_argument(
        "--patient",
        dest="app_patient",
        metavar="ID",
        help="the patient (default: the only patient, or the demo patient with --demo)",
    )
    group.add_argument(
        "--demo",
        dest="app_demo",
        action="store_true",
        help="seed demo data (patient demo-001) if it is not there yet; makes the database's folder",
    )
    group.add_argument("--speed", dest="app_speed", type=finite_number(0.1, 100.0), metavar="X", help=SPEED_HELP)
    group.add_argument(
        "--fault",
        dest="app_faults",
        action="append",
        metavar="KIND@SECONDS[:CHANNEL]",
        help="simulation only, repeatable: a fault in the simulated finger, to see a safety stop "
        "(as in `exo-session run --fault`)",
    )
    add_database_option(group)


def _sim(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "sim",
        help="run the report's step, ramp and sine experiments on the simulated test bed",
        description="Simulate the report's linear test bed (pump + FAM + load) under PI, MRAC or hybrid control.",
    )
    p.add_argument(
        "--controller",
        choices=CONTROLLERS,
        default="pi",
        help="position controller: the report's PI or MRAC, or hybrid (reference model + model "
        "feed-forward + PI); default pi",
    )
    p.add_argument("--signal", choices=SIGNALS, default="step", help="desired strain signal (default step)")
    p.add_argument("--all", action="store_true", help="run all nine controller × signal experiments beside Table 3")
    p.add_argument(
        "--trials",
        type=whole_number(1, 1000),
        default=1,
        help="trials; more than 1 adds seeded sensor noise and plant spread (default 1: the noise-free simulation)",
    )
    p.add_argument("--seed", type=whole_number(0, 2**32 - 1), default=0, help="seed of the trial variation (default 0)")
    p.add_argument(
        "--kp", type=finite_number(0.0, 100.0), default=REPORT_KP, help=f"PI proportional gain (default {REPORT_KP})"
    )
    p.add_argument(
        "--ki", type=finite_number(0.0, 100.0), default=REPORT_KI, help=f"PI integral gain (default {REPORT_KI})"
    )
    p.add_argument(
        "--anti-windup", action="store_true", help="PI stops integrating while saturated (off reproduces the report)"
    )
    p.add_argument(
        "--mrac-gains",
        choices=("experiment", "simulation"),
        default="experiment",
        help="Table 2 initial gains for MRAC (default experiment)",
    )
    p.add_argument("--friction", action="store_true", help="realistic pump: dry friction plus the rig's 0.53 PWM boost")
    p.add_argument(
        "--load",
        type=finite_number(0.0, MAX_LOAD_N, "N"),
        default=0.0,
        metavar="NEWTONS",
        help="hanging load in newtons on top of the bladder's own stiffness (default 0)",
    )
    p.add_argument(
        "--plant-gain",
        type=finite_number(*PLANT_GAIN_RANGE),
        default=1.0,
        metavar="X",
        help="the true FAM's strain per volume is X times the nominal model's, which every controller "
        "keeps (default 1)",
    )
    p.add_argument(
        "--amplitude",
        type=float,
        default=REPORT_AMPLITUDE,
        metavar="STRAIN",
        help=f"peak desired strain (default {REPORT_AMPLITUDE})",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--plot", type=output_file, metavar="FILE.png", help="write a report-style plot")
    p.add_argument("--csv", type=output_file, metavar="FILE", help="write the (mean) series as CSV")
    p.add_argument(
        "--out-dir",
        type=output_folder,
        default=Path("plots"),
        metavar="DIR",
        help="with --all: the folder for the nine plots (default ./plots)",
    )
    p.add_argument(
        "--workers",
        type=whole_number(1, 256),
        default=None,
        help="with --all: processes to run the experiments in (default: one per core it may use)",
    )
    p.set_defaults(handler="app.commands.sim:run")


def _compare(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "compare",
        help="compare PI, MRAC and hybrid over the report's loads and a ±30%% plant-gain error",
        description="Run every controller on every signal under the report's hanging loads (0, 2.93, 5.26, "
        "7.58 N) and a ±30% error in the FAM's strain per volume, with and without friction, "
        "and print one table with each result's verdict.",
    )
    p.add_argument(
        "--trials",
        type=whole_number(2, 1000),
        default=30,
        help="seeded trials per experiment, with sensor noise and plant spread (default 30, as the report)",
    )
    p.add_argument("--seed", type=whole_number(0, 2**32 - 1), default=0, help="seed of the trial variation (default 0)")
    p.add_argument(
        "--signal",
        choices=SIGNALS,
        action="append",
        dest="signals",
        metavar="{" + ",".join(SIGNALS) + "}",
        help="only this signal (repeatable; default all three)",
    )
    p.add_argument(
        "--workers",
        type=whole_number(1, 256),
        default=None,
        help="processes to run experiments in (default: one per core it may use)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(handler="app.commands.compare:run")


def _protocol(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "protocol",
        help="list, show, validate and export tendon-glide protocols",
        description="Tendon-glide protocols: the built-ins and TOML files a therapist writes (docs/protocols.md).",
    )
    actions = _actions(parser, "actions")
    listing = actions.add_parser("list", help="the built-in protocols with their planned duration")
    listing.set_defaults(handler="app.commands.protocol:run_list")

    show = actions.add_parser("show", help="a readable summary of a protocol, or its validated JSON")
    show.add_argument("protocol", metavar="NAME_OR_FILE", help="a built-in name or a protocol file")
    show.add_argument("--json", action="store_true", help="print the protocol as its validated JSON")
    show.set_defaults(handler="app.commands.protocol:run_show")

    validate = actions.add_parser(
        "validate", help="check a protocol file; exit 2 with one line naming the field if bad"
    )
    validate.add_argument("file", metavar="FILE", help="a protocol file (.toml)")
    validate.set_defaults(handler="app.commands.protocol:run_validate")

    export = actions.add_parser("export", help="write a protocol as a TOML file to start a new one from")
    export.add_argument("protocol", metavar="NAME", help="a built-in name or a protocol file")
    export.add_argument(
        "-o", "--output", type=output_file, required=True, metavar="FILE", help="the TOML file to write"
    )
    export.set_defaults(handler="app.commands.protocol:run_export")

    schema = actions.add_parser("schema", help="the JSON Schema of a protocol file")
    schema.add_argument("-o", "--output", type=output_file, metavar="FILE", help="write it here instead of printing it")
    schema.set_defaults(handler="app.commands.protocol:run_schema")


def _run(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "run",
        help="run one tendon-glide session on a rig",
        description="Run a protocol on the simulated finger (or a real rig) through the "
        "controllers and the safety supervisor.",
    )
    p.add_argument(
        "--rig",
        type=rig_url,
        default="sim",
        metavar="sim|URL",
        help="sim (the simulated finger) or the rig's pyserial URL, e.g. /dev/ttyACM0 (default sim)",
    )
    p.add_argument("--protocol", required=True, metavar="NAME|FILE", help="a built-in protocol name or a TOML file")
    p.add_argument("--controller", choices=CONTROLLERS, default="pi", help="position controller (default pi)")
    p.add_argument("--fast", action="store_true", help="simulation only: run on a synthetic clock, as fast as possible")
    p.add_argument(
        "--seed", type=whole_number(0, 2**31 - 1), default=0, help="seed of the simulated finger (default 0)"
    )
    p.add_argument(
        "--finger",
        choices=FINGERS,
        default="typical",
        help="simulation only: the simulated patient's finger (default typical)",
    )
    p.add_argument(
        "--fault", action="append", default=[], metavar="SPEC", help=f"simulation only, repeatable: {FAULT_HELP}"
    )
    p.add_argument("--samples", type=output_file, metavar="FILE.csv", help="write every control tick as CSV")
    p.add_argument("--json", action="store_true", help="print a JSON summary instead of a table")
    p.add_argument(
        "--patient", metavar="ID", help="record the session for this patient (without it nothing is recorded)"
    )
    add_database_option(p)
    p.set_defaults(handler="app.commands.run:run")


def _safety(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("safety", help="safety evidence: the simulated fault campaign")
    actions = _actions(p, "safety commands")
    c = actions.add_parser(
        "campaign", help="run simulated sessions with every fault kind and judge them by the true angles"
    )
    c.add_argument("--sessions", type=whole_number(9, 100_000), default=216, help="sessions to run (default 216)")
    c.add_argument("--seed", type=whole_number(0, 2**31 - 1), default=1, help="seed of fault times, channels, patients")
    c.add_argument(
        "--protocol",
        default="tendon-glide-standard",
        metavar="NAME|FILE|random",
        help="protocol to run; random: a random valid protocol per session, from its seed",
    )
    c.add_argument("--markdown", type=output_file, metavar="FILE", help="also write the result table as Markdown")
    c.add_argument("--json", action="store_true", help="print every session's result as JSON")
    c.set_defaults(handler="app.commands.safety:campaign")


def _patient(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("patient", help="add, list and show patients", description="Patients in the record.")
    actions = _actions(p, "actions")

    add = actions.add_parser("add", help="add a patient", description="Add a patient to the record.")
    add.add_argument("identifier", metavar="ID", help="the patient's identifier (letters, digits, '.', '_', '-')")
    add.add_argument("--name", required=True, help="full name")
    add.add_argument("--birth-date", type=calendar_date, metavar="YYYY-MM-DD")
    add.add_argument("--hand", choices=HANDS, help="the affected hand")
    add.add_argument("--notes", help="free-text notes (left out of de-identified exports)")
    add_login_options(add)
    add_database_option(add)
    add.set_defaults(handler="app.commands.patient:run_add")

    listing = actions.add_parser("list", help="list patients", description="List the patients in the record.")
    listing.add_argument("--json", action="store_true", help="print JSON")
    add_database_option(listing)
    listing.set_defaults(handler="app.commands.patient:run_list")

    show = actions.add_parser("show", help="show one patient", description="Show a patient, assignments and progress.")
    show.add_argument("identifier", metavar="ID")
    show.add_argument("--json", action="store_true", help="print JSON")
    add_database_option(show)
    show.set_defaults(handler="app.commands.patient:run_show")


def _assign(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "assign",
        help="prescribe a protocol to a patient on a schedule",
        description="Assign a protocol version to a patient with an RFC 5545 RRULE schedule.",
    )
    p.add_argument("--patient", required=True, metavar="ID")
    p.add_argument("--protocol", required=True, metavar="NAME|FILE", help="a built-in protocol or a TOML file")
    p.add_argument(
        "--rrule",
        default="FREQ=DAILY;BYHOUR=9,14,19;BYMINUTE=0",
        help="when sessions are due (default: daily at 9:00, 14:00 and 19:00)",
    )
    p.add_argument("--start", type=local_time, metavar="DATE[THH:MM]", help="first day (default: today)")
    p.add_argument(
        "--end", type=local_time, metavar="DATE[THH:MM]", help="the schedule ends before this (default: open)"
    )
    p.add_argument(
        "--timezone",
        default="UTC",
        metavar="ZONE",
        help="the patient's IANA time zone, e.g. Europe/Paris (default UTC)",
    )
    add_login_options(p, "the prescribing clinician, who signs the prescription")
    p.add_argument("--json", action="store_true", help="print the assignment as JSON")
    add_database_option(p)
    p.set_defaults(handler="app.commands.assign:run")


def _history(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "history",
        help="list a patient's sessions",
        description="A patient's sessions: when, how they ended, how much was recorded.",
    )
    p.add_argument("--patient", required=True, metavar="ID", help="the patient's identifier")
    add_date_range_options(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    add_database_option(p)
    p.set_defaults(handler="app.commands.history:run")


def _export(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "export",
        help="export a patient's record: csv, json, fhir, report (PDF) or ics",
        description="Export a patient's record. The same record exports to the same bytes.",
    )
    p.add_argument("--patient", required=True, metavar="ID", help="the patient's identifier")
    add_date_range_options(p)
    p.add_argument(
        "--format",
        required=True,
        choices=EXPORT_FORMATS,
        help="csv: a zip of one CSV per table; json: one document; fhir: an R4 Bundle; "
        "report: a PDF for the clinician; ics: the schedule as iCalendar",
    )
    p.add_argument("-o", "--output", required=True, type=output_file, metavar="PATH", help="the file to write")
    p.add_argument(
        "--deidentify",
        action="store_true",
        help="drop name, birth date and free text, pseudonymise the ID, shift all dates by a fixed number of weeks",
    )
    p.add_argument("--samples", action="store_true", help="csv and json: add every 100 Hz sample (large)")
    add_login_options(p, "the clinician exporting identifying data (not asked with --deidentify)")
    add_database_option(p)
    p.set_defaults(handler="app.commands.export:run")


def _db(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "db", help="upgrade, back up or check the database", description="Look after the record's database."
    )
    actions = _actions(p, "actions")
    up = actions.add_parser("upgrade", help="bring the schema to this version's revision")
    add_database_option(up)
    up.set_defaults(handler="app.commands.db:run_upgrade")
    copy = actions.add_parser("backup", help="write a consistent SQLite copy of the database")
    copy.add_argument(
        "-o",
        "--output",
        required=True,
        type=output_file,
        metavar="FILE",
        help="the backup file: a new one, or see --force",
    )
    copy.add_argument(
        "--force",
        action="store_true",
        help="replace FILE if it is an older backup of this record (never anything else)",
    )
    add_login_options(copy, "the clinician taking the copy of everything identifying")
    add_database_option(copy)
    copy.set_defaults(handler="app.commands.db:run_backup")
    probe = actions.add_parser("check", help="integrity, schema revision and row counts (changes nothing)")
    probe.add_argument("--json", action="store_true", help="print JSON")
    add_database_option(probe)
    probe.set_defaults(handler="app.commands.db:run_check")


def _rig(commands: argparse._SubParsersAction) -> None:
    rig = commands.add_parser(
        "rig",
        help="the real finger rig: ports, check, calibrate, emulate",
        description="Work with the finger rig on a serial port (or its emulator).",
    )
    actions = _actions(rig, "rig commands")

    ports = actions.add_parser(
        "ports", help="list the serial ports", description="List the serial ports; an mbed is marked."
    )
    ports.set_defaults(handler="app.commands.rig:run_ports")

    check = actions.add_parser(
        "check",
        help="handshake, show the device, its calibration and a few readings",
        description="Handshake with the rig and show what it is and what it reads.",
    )
    check.add_argument("--port", type=port_url, metavar="URL", help=PORT_HELP)
    check.add_argument("--readings", type=whole_number(1, 1000), default=5, help="readings to show (default 5)")
    check.set_defaults(handler="app.commands.rig:run_check")

    calibrate = actions.add_parser(
        "calibrate",
        help="measure the flex sensors and plungers, store the result",
        description="Walk through extension and flexion of each joint and a known "
        "displacement of each plunger; store the mapping for this device.",
    )
    calibrate.add_argument("--port", type=port_url, metavar="URL", help=PORT_HELP)
    calibrate.add_argument(
        "--factory",
        action="store_true",
        help="once at manufacture, on the factory's fixture: keep the result in the rig itself, "
        "as its factory calibration (your own calibration overrides it)",
    )
    calibrate.set_defaults(handler="app.commands.rig:run_calibrate")

    emulate = actions.add_parser(
        "emulate",
        help="an emulated rig on a pseudo-terminal (prints its path)",
        description="Serve wire protocol 1 on a new pseudo-terminal until Ctrl-C or SIGTERM.",
    )
    emulate.add_argument(
        "--seed",
        type=whole_number(0, 2**32 - 1),
        default=0,
        help="seed of the emulated device: its id and sensor gains and offsets (default 0)",
    )
    emulate.set_defaults(handler="app.commands.rig:run_emulate")


def _therapist(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "therapist",
        help="the therapist's app: patients, protocols, schedules, review",
        description="Open the therapist's app, behind a clinician's passphrase (the record's first clinician "
        "is added at a terminal: exo-session clinician add ID --name NAME --admin).",
    )
    p.add_argument("--clinician", metavar="ID", help="the clinician logging in (default: the only one)")
    add_database_option(p)
    p.set_defaults(handler="app.commands.therapist:run")


def _clinician(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "clinician",
        help="add, list, disable, enable, unlock and reset clinicians",
        description="The record's clinicians. The first is added with --admin at a terminal; after that an "
        "admin (--clinician ADMIN-ID, asked their passphrase) adds and looks after the others.",
    )
    actions = _actions(p, "actions")
    add = actions.add_parser(
        "add",
        help="add a clinician (the record's first: with --admin); asks the new passphrase twice",
        description="Add a clinician with a new passphrase, asked twice and never echoed. On a record with no "
        "clinician this sets up its first admin (--admin) and signs the prescriptions made before signing.",
    )
    add.add_argument("identifier", metavar="ID", help="the clinician's identifier (letters, digits, '.', '_', '-')")
    add.add_argument("--name", required=True, help="full name, as the audit log and the reports show it")
    add.add_argument("--admin", action="store_true", help="may add, disable, unlock and reset clinicians")
    add_login_options(add, "the admin adding them (not on a record with no clinician yet)")
    add_database_option(add)
    add.set_defaults(handler="app.commands.clinician:run_add")

    listing = actions.add_parser("list", help="the clinicians: ID, name, state, admin")
    listing.add_argument("--json", action="store_true", help="print JSON")
    add_database_option(listing)
    listing.set_defaults(handler="app.commands.clinician:run_list")

    for action, what in (
        ("disable", "no more logins; what they signed stays valid"),
        ("enable", "may log in again"),
        ("unlock", "after too many wrong passphrases"),
        ("reset", "a new passphrase, asked twice (and a new key); unlocks too"),
    ):
        change = actions.add_parser(action, help=f"{action} a clinician: {what}")
        change.add_argument("identifier", metavar="ID", help="the clinician's identifier")
        add_login_options(change, "the admin doing it")
        add_database_option(change)
        change.set_defaults(handler=f"app.commands.clinician:run_{action}")


def _server(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "server",
        help="the clinic server: an HTTPS API for the patients' home devices (docs/server.md)",
        description="Serve the clinic's record to enrolled home devices over HTTPS until Ctrl-C or SIGTERM. "
        "Plain HTTP only on a loopback address. Several processes on one database serve the same clinic.",
    )
    p.add_argument(
        "--listen",
        type=listen_address,
        required=True,
        metavar="HOST:PORT",
        help="the address and port to listen on, e.g. 0.0.0.0:8443",
    )
    p.add_argument("--tls-cert", type=input_file, metavar="FILE", help="the server's certificate chain (PEM)")
    p.add_argument("--tls-key", type=input_file, metavar="FILE", help="the certificate's private key (PEM)")
    p.add_argument("--log", type=output_file, metavar="FILE", help="append the request log here too (always on stderr)")
    p.add_argument(
        "--rate-per-minute",
        type=whole_number(1, 1_000_000),
        default=600,
        metavar="N",
        help="requests per minute per device, kept by each server process on its own (default 600)",
    )
    add_database_option(p)
    p.set_defaults(handler="app.commands.server:run")


def _device(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "device",
        help="patients' home devices at the clinic: enrolment codes, list, revoke",
        description="The home devices enrolled with this clinic's record (docs/server.md).",
    )
    actions = _actions(p, "actions")
    code = actions.add_parser(
        "enrol-code",
        help="a one-time code (24 h) that enrols one device for a patient",
        description="Make a one-time enrolment code for a patient's home device: single use, valid 24 hours.",
    )
    code.add_argument("--patient", required=True, metavar="ID", help="the patient whose device it enrols")
    add_login_options(code, "the clinician making the code")
    add_database_option(code)
    code.set_defaults(handler="app.commands.device:run_enrol_code")

    listing = actions.add_parser("list", help="the enrolled devices: patient, label, last seen, revoked")
    listing.add_argument("--patient", metavar="ID", help="only this patient's devices")
    listing.add_argument("--json", action="store_true", help="print JSON")
    add_database_option(listing)
    listing.set_defaults(handler="app.commands.device:run_list")

    revoke = actions.add_parser(
        "revoke", help="revoke a device: its token stops working at once (it needs a new enrolment code)"
    )
    revoke.add_argument(
        "device_id", type=whole_number(1, 2**31 - 1), metavar="DEVICE_ID", help="as device list shows it"
    )
    add_login_options(revoke, "the clinician revoking it")
    add_database_option(revoke)
    revoke.set_defaults(handler="app.commands.device:run_revoke")


def _enrol(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "enrol",
        help="enrol this home record with the clinic's server, with a code from the clinic",
        description="Exchange a one-time code from the clinic for this device's token, check the server's "
        "certificate (pinned to --ca-file when given), then sync once.",
    )
    p.add_argument(
        "--server", type=server_url, required=True, metavar="URL", help="the clinic server, https://HOST:PORT"
    )
    p.add_argument("--code", required=True, metavar="CODE", help="the enrolment code, e.g. K7QM-2XDA-9TRH-CP4W")
    p.add_argument(
        "--ca-file", type=input_file, metavar="FILE", help="the clinic's CA certificate (PEM), pinned for every sync"
    )
    p.add_argument(
        "--label", metavar="TEXT", help="what the clinic's device list calls this device (default: the computer's name)"
    )
    add_database_option(p)
    p.set_defaults(handler="app.commands.enrol:run")


def _sync(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "sync",
        help="push finished sessions to the clinic and pull the prescriptions",
        description="Push every finished session the clinic has not confirmed and pull the patient's "
        "prescriptions (verified against the clinic's pinned key). Resumes where a cut sync stopped.",
    )
    add_database_option(p)
    p.set_defaults(handler="app.commands.sync:run")
