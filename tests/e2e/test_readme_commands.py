"""Every `exo-session` command in the README's shell blocks, run as a reader would run it, in the
README's order, against a throwaway record: it exits as the README says (0, or the exit code its
comment names) and prints what its comment quotes. A command that asks a clinician's passphrase
runs at a real terminal, where the passphrase is typed at its prompt (and never shown), as the
reader does; it waits for each prompt, not for the clock. The patient app's lines open its home screen
in a real terminal and quit with Q; `run` in real time is stopped with Ctrl-C, as the README says
(its deadline checks relaxed: run_in_real_time says why); the rig lines run against
`exo-session rig emulate`, started as the README starts it."""

from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
from pathlib import Path

import pytest

from app.parser import build_parser
from db.demo import DEMO_CLINICIAN, DEMO_PASSPHRASE
from tests.e2e.relaxed_deadlines import RELAXED_ENV, relaxed
from tests.e2e.terminal import Window, quit_from_the_home_screen
from tests.emulated_rigs import EXO

ROOT = Path(__file__).resolve().parents[2]
#: Commands too long to run in the suite, each with the test that runs the same thing shorter.
TOO_LONG = {
    "exo-session compare": "about a minute of both cores; tests/app/test_compare_cli.py runs it with fewer trials",
    "exo-session safety campaign --sessions 216 --seed 1 --markdown campaign.md": "216 sessions, minutes; tests/exo_driver/sim/test_campaign.py runs the campaign with fewer",
    "exo-session run --rig /dev/pts/N --protocol tendon-glide-standard": "11 minutes in real time; tests/e2e/test_newcomer_rig.py runs the same over a new emulator, shorter",
}
#: Commands that need another machine (the clinic's server and PostgreSQL, a code it printed), each
#: with the test that runs the same commands against a real server process on this one.
ANOTHER_MACHINE = dict.fromkeys(
    (
        "exo-session server --db postgresql+psycopg://exo@db.clinic/exo --listen 0.0.0.0:8443 --tls-cert server.pem --tls-key server.key",
        "exo-session device enrol-code --patient P-0001 --clinician ot-jane",
        "exo-session device list",
        "exo-session device revoke 1 --clinician ot-jane",
        "exo-session enrol --server https://clinic.example:8443 --code 78K7-CZ7E-36KJ-BPH4 --ca-file clinic-ca.pem",
        "exo-session sync",
    ),
    "the clinic's server; tests/app/test_sync_cli.py runs server, device, enrol and sync against a real one",
)
#: The passphrases the reader types for the README's clinicians.
#: The README's passphrases; the demo record's clinician's is public (db/demo.py), and asked when
#: the whole file runs in the README's order: the patient app's `--demo` lines (wall-clock ones,
#: which `make test` runs apart) then have seeded demo-ot into the reader's record.
PASSPHRASES = {"ot-jane": "jane's long passphrase", "ot-sam": "sam's own passphrase", DEMO_CLINICIAN: DEMO_PASSPHRASE}
PROMPT = re.compile(rb"(?:Passphrase of|New passphrase for) ([\w.-]+)(?:, again)?: ")
#: What a line presupposes that the README leaves to the reader ("a patient's own record"): each
#: (arguments, standard input).
PREPARED = {
    "exo-session --db sqlite:///my.db --patient P-0001": [
        (
            [
                "clinician",
                "add",
                "ot-jane",
                "--name",
                "Jane",
                "--admin",
                "--passphrase-stdin",
                "--db",
                "sqlite:///my.db",
            ],
            f"{PASSPHRASES['ot-jane']}\n" * 2,
        ),
        (
            ["patient", "add", "P-0001", "--name", "Ann Example", "--passphrase-stdin", "--db", "sqlite:///my.db"],
            f"{PASSPHRASES['ot-jane']}\n",
        ),
    ],
}


def readme_commands() -> list[tuple[str, str]]:
    """(command, its comment) for each `exo-session` line of the README's sh blocks, in order."""
    blocks = re.findall(r"^```sh\n(.*?)^```", (ROOT / "README.md").read_text(), flags=re.S | re.M)
    lines = [line.strip() for block in blocks for line in block.splitlines()]
    found = []
    for line in lines:
        if line.startswith("exo-session"):
            command, _, comment = line.partition("#")
            found.append((command.strip(), comment.strip()))
    return found


def kind_of(command: str) -> str:
    if command in ANOTHER_MACHINE:  # its files (certificates) are the clinic's: not parsed here
        return "another machine"
    args = build_parser().parse_args(shlex.split(command)[1:])
    if command in TOO_LONG:
        return "too long"
    if args.command is None:
        return "patient app"
    if args.command == "rig" or (args.command == "run" and args.rig != "sim"):
        return "rig"
    if args.command == "run" and not args.fast:
        return "real time"
    if hasattr(args, "passphrase_stdin") and not getattr(args, "deidentify", False):
        return "asks a passphrase"
    return "plain"


COMMANDS = readme_commands()
WALL_CLOCK = {"patient app", "real time", "rig"}


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """The reader's folder, with the default record (EXO_SESSION_DB) and data folder in it."""
    return tmp_path_factory.mktemp("reader")


@pytest.fixture(scope="module")
def env(folder):
    return {
        **os.environ,
        "EXO_SESSION_DB": f"sqlite:///{folder / 'record.db'}",
        "EXO_SESSION_DATA_DIR": str(folder / "data"),
        "PATH": f"{Path(EXO).parent}{os.pathsep}{os.environ['PATH']}",
    }  # as after `source .venv/bin/activate`


class Emulators:
    """The emulated rigs the README's `rig emulate` lines start; later lines use the latest."""

    def __init__(self, folder: Path, env: dict) -> None:
        self.folder, self.env = folder, env
        self.started: list[tuple[subprocess.Popen, str]] = []

    def start(self, command: str) -> None:
        process = subprocess.Popen(
            shlex.split(command), cwd=self.folder, env=self.env, stdout=subprocess.PIPE, text=True
        )
        self.started.append((process, re.search(r"/dev/pts/\d+", process.stdout.readline())[0]))

    def latest(self) -> str:
        process, path = self.started[-1]
        assert process.poll() is None, "the emulator stopped serving"
        return path


@pytest.fixture(scope="module")
def emulators(folder, env):
    """... and, as the README says, each stops on SIGTERM with exit code 0."""
    emulators = Emulators(folder, env)
    yield emulators
    for process, _ in emulators.started:
        process.send_signal(signal.SIGTERM)
        try:
            assert process.wait(timeout=30) == 0
        finally:
            process.kill()


def expected_exit(comment: str) -> int:
    match = re.search(r"exit (\d)", comment)
    return int(match[1]) if match else 0


def quoted(comment: str) -> list[str]:
    return re.findall(r'"([^"]+)"', comment)


def run_plain(command: str, folder: Path, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run(shlex.split(command), cwd=folder, env=env, capture_output=True, text=True, timeout=600)


def run_asking_passphrases(command: str, folder: Path, env: dict) -> tuple[int, str]:
    """(exit code, all it showed) of a command run at a terminal, each passphrase typed at its prompt."""
    window = Window(shlex.split(command), cwd=folder, env=env)
    try:
        shown = window.answer_until_exit(PROMPT, lambda prompt: PASSPHRASES[prompt[1].decode()]).decode()
        return window.exit_code(), shown
    finally:
        window.close()


def run_patient_app(command: str, folder: Path, env: dict) -> None:
    quit_from_the_home_screen(Window(shlex.split(command), cwd=folder, env=env))


def run_in_real_time(command: str, folder: Path, env: dict) -> None:
    """The reader's line, its arguments as typed, to the real program (terminal, Ctrl-C, output),
    with the supervisor's deadlines relaxed in it: what the line promises is that Ctrl-C is STOP,
    and on a loaded test machine a stall would stop the session first, a correct hold that leaves
    Ctrl-C untried (tests/e2e/relaxed_deadlines.py; the deadline checks have tests of their own)."""
    window = Window(relaxed(*shlex.split(command)[1:]), cwd=folder, env={**env, **RELAXED_ENV})
    try:
        window.read_until("%")  # its progress line: the session runs
        window.process.send_signal(signal.SIGINT)  # Ctrl-C
        window.read_until("stopped after")
        assert window.exit_code() == 0
    finally:
        window.close()


def cases():
    for command, comment in COMMANDS:
        kind = kind_of(command)
        marks = [pytest.mark.wall_clock] if kind in WALL_CLOCK else []
        yield pytest.param(command, comment, kind, marks=marks, id=command.removeprefix("exo-session ") or "app")


@pytest.mark.parametrize("command, comment, kind", cases())
def test_the_readme_command(command, comment, kind, folder, env, request):
    for prepared, stdin in PREPARED.get(command, []):
        subprocess.run([EXO, *prepared], cwd=folder, env=env, input=stdin, text=True, check=True, capture_output=True)
    if kind == "another machine":  # run by the test ANOTHER_MACHINE names, against a real server
        assert shlex.split(command)[1] in ("server", "device", "enrol", "sync"), command
        return
    if kind == "too long":  # parsed as the reader types it; run shorter by the test TOO_LONG names
        args = build_parser().parse_args(shlex.split(command)[1:])
        assert args.handler and args.command, command
        return
    if kind == "patient app":
        run_patient_app(command, folder, env)
        return
    if kind == "real time":
        run_in_real_time(command, folder, env)
        return
    if kind == "asks a passphrase":
        code, shown = run_asking_passphrases(command, folder, env)
        assert code == expected_exit(comment), shown
        assert "Passphrase of " in shown or "New passphrase for " in shown, shown
        for text in quoted(comment):
            assert text in shown, (text, shown)
        assert "Traceback" not in shown and not any(p in shown for p in PASSPHRASES.values()), shown
        return
    if kind == "rig":
        emulators = request.getfixturevalue("emulators")
        if command.startswith("exo-session rig emulate"):
            emulators.start(command)
            emulators.latest()
            return
        command = re.sub(r"/dev/pts/\w+", emulators.latest(), command)
    result = run_plain(command, folder, env)
    lines = result.stderr.strip().splitlines()
    if command in ("exo-session rig check", "exo-session rig calibrate") and "no mbed on USB" in result.stderr:
        assert result.returncode == 2 and len(lines) == 1  # README: none on USB is a usage error (exit 2)
        return
    assert result.returncode == expected_exit(comment), result.stderr
    for text in quoted(comment):
        assert text in result.stdout, (text, result.stdout)
    assert "Traceback" not in result.stderr


def test_every_long_command_excused_is_in_the_readme():
    assert set(TOO_LONG) <= {command for command, _ in COMMANDS}
    assert set(ANOTHER_MACHINE) <= {command for command, _ in COMMANDS}
    assert set(PREPARED) <= {command for command, _ in COMMANDS}
