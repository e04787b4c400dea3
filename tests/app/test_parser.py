"""The command line's one parser, through `app.cli.main` in this process: what each way of typing a
command does, including the ones a token scan once got wrong."""

from __future__ import annotations

import subprocess
import sys

import pytest

from app import parser
from app.tui.patient_app import PatientApp
from db import list_patients, open_database
from tests.cli import run_cli

RUN_ARGS = ["--rig", "sim"]  # with --db and --demo: the Makefile's RUN_ARGS


def one_line_error(capsys, *argv: str) -> str:
    code, out, err = run_cli(capsys, *argv)
    assert code == 2 and out == "" and len(err.splitlines()) == 1, (code, out, err)
    return err


@pytest.fixture
def app_runs(monkeypatch):
    """The patient app opens as far as its first screen would; what it was started with is kept."""
    started: list[PatientApp] = []
    monkeypatch.setattr(PatientApp, "run", lambda self, *a, **k: started.append(self))
    return started


def test_make_runs_arguments_open_the_patient_app_and_make_the_demo_folder(capsys, tmp_path, app_runs):
    database = tmp_path / "not-yet" / "exo-session.db"
    code, _, err = run_cli(capsys, "--db", f"sqlite:///{database}", "--demo", *RUN_ARGS)
    assert code == 0, err
    assert [app.handle.patient_id for app in app_runs] == ["demo-001"]
    assert database.is_file()
    assert [p.identifier for p in list_patients(open_database(f"sqlite:///{database}"))] == ["demo-001"]


@pytest.mark.parametrize("value", ["run", "export", "sim", "therapist"])
def test_a_command_name_as_the_patient_is_a_patient(capsys, tmp_path, value):
    err = one_line_error(capsys, "--db", f"sqlite:///{tmp_path / 'x.db'}", "--patient", value)
    assert f"patient {value}: no such patient" in err


def test_a_command_name_as_a_fault_is_a_bad_fault(capsys):
    assert "--fault: expected KIND@SECONDS" in one_line_error(capsys, "--fault", "sim")


def test_a_command_name_as_the_database_is_a_bad_database_url(capsys):
    assert "--db 'db': not a database URL" in one_line_error(capsys, "--db", "db", "patient", "list")


@pytest.mark.parametrize(
    "flag, value",
    [("--rig", "sim"), ("--patient", "P-0001"), ("--demo", None), ("--speed", "2"), ("--fault", "stuck@1")],
)
def test_a_patient_app_option_before_a_command_is_refused(capsys, flag, value):
    given = [flag] if value is None else [flag, value]
    err = one_line_error(capsys, *given, "run", "--protocol", "tendon-glide-gentle", "--fast")
    assert f"{flag} before 'run' would be ignored" in err


def test_an_abbreviated_option_is_refused_before_anything_runs(capsys):
    err = one_line_error(capsys, "--pat", "P-0001", "run", "--protocol", "tendon-glide-standard", "--fast")
    assert "unrecognized option --pat (did you mean --patient?)" in err


def test_an_abbreviated_option_of_a_command_is_refused(capsys):
    err = one_line_error(capsys, "run", "--pat", "P-0001", "--protocol", "tendon-glide-gentle", "--fast")
    assert "unrecognized arguments: --pat P-0001" in err


def test_help_before_a_command_lists_every_command(capsys):
    code, out, _ = run_cli(capsys, "-h", "run")
    assert code == 0
    commands = out.split("commands:")[1]
    for name in (
        "sim",
        "protocol",
        "run",
        "safety",
        "patient",
        "assign",
        "history",
        "export",
        "db",
        "compare",
        "rig",
        "therapist",
        "clinician",
    ):
        assert f"\n    {name} " in commands, name


GATED = [
    ["clinician", "add", "ID", "--name", "N"],
    *[["clinician", action, "ID"] for action in ("disable", "enable", "unlock", "reset")],
    ["patient", "add", "ID", "--name", "N"],
    ["assign", "--patient", "P", "--protocol", "X"],
    ["export", "--patient", "P", "--format", "json", "-o", "x.json"],
    ["db", "backup", "-o", "x.db"],
]
NOT_GATED = [
    ["clinician", "list"],
    ["patient", "list"],
    ["patient", "show", "P"],
    ["history", "--patient", "P"],
    ["run", "--protocol", "X", "--patient", "P"],
    ["db", "check"],
    ["db", "upgrade"],
]


@pytest.mark.parametrize("argv", GATED, ids=" ".join)
def test_each_command_that_writes_who_may_change_the_record_names_its_clinician(argv):
    args = parser.build_parser().parse_args([*argv, "--clinician", "ot-jane", "--passphrase-stdin"])
    assert (args.clinician, args.passphrase_stdin) == ("ot-jane", True)


@pytest.mark.parametrize("argv", NOT_GATED, ids=" ".join)
def test_reading_and_running_a_prescribed_session_ask_no_passphrase(capsys, argv):
    one_line_error(capsys, *argv, "--passphrase-stdin")


def test_a_misspelt_command_is_named_with_the_one_meant(capsys):
    assert "unknown command 'simm' (did you mean sim?)" in one_line_error(capsys, "simm")


def test_a_command_without_its_action_names_the_actions(capsys):
    err = one_line_error(capsys, "db")
    assert "exo-session db: choose one of upgrade, backup, check" in err


def test_version_prints_the_distributions_version_and_the_record_schema_it_writes(capsys):
    from importlib import metadata

    from db.database import head_revision

    ran = run_cli(capsys, "--version")
    assert ran.returncode == 0 and ran.stderr == ""
    assert ran.stdout == f"exo-session {metadata.version('exo-session')} (record schema {head_revision()})\n"


def test_building_the_parser_imports_nothing_heavy():
    """In a new interpreter: this process has imported all of them already."""
    code = (
        "import sys; import app.cli; app.parser.build_parser(); "
        "heavy = [m for m in ('sqlalchemy', 'scipy', 'textual', 'matplotlib', 'numpy', 'pydantic') if m in sys.modules]; "
        "print(heavy)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"


def test_choices_restated_in_the_parser_equal_their_sources():
    from db.export import FORMATS
    from db.store import HANDS
    from exo_driver.controllers.pi import REPORT_KI, REPORT_KP
    from exo_driver.runtime.session_builder import CONTROLLER_NAMES
    from exo_driver.sim.faults import FAULT_KINDS
    from exo_driver.sim.simulated_finger import PATIENTS
    from exo_driver.testbed.experiments import CONTROLLERS, REPORT_AMPLITUDE, SIGNALS

    assert parser.CONTROLLERS == CONTROLLERS == CONTROLLER_NAMES
    assert parser.SIGNALS == SIGNALS
    assert tuple(sorted(PATIENTS)) == parser.FINGERS
    assert parser.EXPORT_FORMATS == FORMATS
    assert parser.HANDS == HANDS
    assert (parser.REPORT_KP, parser.REPORT_KI, parser.REPORT_AMPLITUDE) == (REPORT_KP, REPORT_KI, REPORT_AMPLITUDE)
    assert parser.FAULT_HELP.endswith(", ".join(FAULT_KINDS))
