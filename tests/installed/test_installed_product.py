"""The product as a clinic installs it on a patient's computer: the wheel (built from the sdist) in a
new virtual environment with the lock's packages, run from a folder outside the repository with
no PYTHONPATH and none of the suite's settings, as a user runs it: both apps start in a real
terminal, a prescribed session runs (--fast) and is recorded with the version `--version` prints,
every export format writes its file, the clinic server answers, `rig emulate` serves a device.

Only that each starts and does its job; what each does in detail is the editable suite's. The
environment is made once for the module (the lock from uv's cache: seconds); bytecode is written
as the commands import it, as on a user's computer (PYTHONDONTWRITEBYTECODE left out).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import tomllib
import zipfile
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
import tomli_w

from db.database import head_revision
from db.demo import DEMO_CLINICIAN, DEMO_PASSPHRASE
from tests.app.clinic_world import wait_for_log
from tests.e2e.short_protocols import short_protocol_file
from tests.e2e.terminal import HANG_S, Window, quit_from_the_home_screen
from tests.installed.built import PACKAGES, ROOT, build_wheel
from tests.throwaway_tls import free_port

pytestmark = pytest.mark.wall_clock  # real terminals, a server, an emulated rig: paced by the clock

UV = Path(sys.executable).with_name("uv")
#: Settings of the suite (or of the developer's shell) that a patient's computer does not have.
NOT_ON_A_USERS_COMPUTER = ("PYTHONPATH", "PYTHONHOME", "PYTHONDONTWRITEBYTECODE", "VIRTUAL_ENV")
CTRL_Q = b"\x11"
DEMO_PATIENT = "demo-001"  # the patient `--demo` seeds (db/demo.py)


@dataclass(frozen=True)
class Installed:
    venv: Path
    home: Path  # the user's working folder, outside the repository
    data: Path  # the user data folder (EXO_SESSION_DATA_DIR)

    @property
    def exe(self) -> Path:
        return self.venv / "bin" / "exo-session"

    def run(self, *args: str, stdin: str = "") -> subprocess.CompletedProcess:
        return subprocess.run(
            [str(self.exe), *args], cwd=self.home, input=stdin, capture_output=True, text=True, timeout=HANG_S
        )

    def run_as_clinician(self, *args: str) -> subprocess.CompletedProcess:
        """A command that asks the demo clinician's passphrase, piped as a script gives it."""
        return self.run(*args, "--clinician", DEMO_CLINICIAN, "--passphrase-stdin", stdin=DEMO_PASSPHRASE + "\n")

    def window(self, *args: str) -> Window:
        return Window([str(self.exe), *args], env={}, cwd=self.home)


def _uv(*args: str) -> None:
    done = subprocess.run([str(UV), *args], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Installed:
    """The wheel and the lock in a new virtual environment (no editable install, no pip)."""
    folder = tmp_path_factory.mktemp("installed")
    assert not folder.is_relative_to(ROOT)
    wheel = build_wheel(folder / "build")
    venv = folder / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=HANG_S)
    python = str(venv / "bin" / "python")
    _uv("pip", "install", "--quiet", "--python", python, "--require-hashes", "-r", str(ROOT / "requirements/app.txt"))
    _uv("pip", "install", "--quiet", "--python", python, "--no-deps", str(wheel))
    _uv("pip", "check", "--quiet", "--python", python)  # the lock holds all the wheel asks for
    (folder / "home").mkdir()
    return Installed(venv, folder / "home", folder / "data")


def as_a_user_runs_it(environment: pytest.MonkeyPatch, installed: Installed) -> None:
    """The user's environment: the new environment's bin first on PATH (as after activating it),
    its own data folder, and nothing of the suite's."""
    for name in [*NOT_ON_A_USERS_COMPUTER, *(n for n in os.environ if n.startswith("EXO_SESSION_"))]:
        environment.delenv(name, raising=False)
    environment.setenv("EXO_SESSION_DATA_DIR", str(installed.data))
    environment.setenv("PATH", f"{installed.venv / 'bin'}{os.pathsep}{os.environ['PATH']}")


@pytest.fixture(autouse=True)
def users_environment(installed, monkeypatch):
    as_a_user_runs_it(monkeypatch, installed)


@pytest.fixture(scope="module")
def record(installed) -> str:
    """The patient app as `make run` starts it, from the wheel, on a new record with demo data:
    its home screen shown, Q quits with exit code 0. The record is the later tests' patient's."""
    url = f"sqlite:///{installed.home / 'exo-session.db'}"
    with pytest.MonkeyPatch.context() as environment:  # a module's fixture: set up before the tests' own
        as_a_user_runs_it(environment, installed)
        quit_from_the_home_screen(installed.window("--db", url, "--demo", "--rig", "sim"))
    return url


def test_what_runs_is_the_wheel_installed_in_the_new_environment(installed):
    code = f"import {', '.join(PACKAGES)}; print('\\n'.join(m.__file__ for m in ({', '.join(PACKAGES)})))"
    done = subprocess.run(
        [str(installed.venv / "bin" / "python"), "-c", code], cwd=installed.home, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    site = installed.venv / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    assert [Path(line).parent for line in done.stdout.splitlines()] == [site / package for package in PACKAGES]
    assert installed.exe.read_text().splitlines()[0] == f"#!{installed.venv / 'bin' / 'python'}"


@pytest.fixture(scope="module")
def version() -> str:
    """The distribution's version: pyproject.toml, its one source."""
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]


def test_version_prints_pyprojects_version_and_the_record_schema(installed, version):
    done = installed.run("--version")
    assert (done.returncode, done.stdout, done.stderr) == (
        0,
        f"exo-session {version} (record schema {head_revision()})\n",
        "",
    )


def test_the_patient_app_starts_on_its_home_screen(record, installed):
    assert (installed.home / "exo-session.db").is_file()  # the `record` fixture drove it: home screen, Q, exit 0


def test_the_therapist_app_logs_in_and_shows_the_caseload(record, installed):
    window = installed.window("therapist", "--db", record)
    try:
        window.read_until("Therapist login")
        window.type(DEMO_PASSPHRASE.encode() + b"\r")  # the demo clinician's ID is filled in
        window.read_until(f"clinician {DEMO_CLINICIAN}")
        window.read_until(DEMO_PATIENT)  # the caseload's row
        window.type(CTRL_Q)
        assert window.exit_code() == 0
    finally:
        window.close()


def smoke_protocol(folder: Path) -> Path:
    """One pose held a second, named as no stored protocol is: a short session to prescribe."""
    path = short_protocol_file(folder / "smoke.toml", {"straight-fist": 1.0})
    path.write_text(tomli_w.dumps({**tomllib.loads(path.read_text()), "name": "smoke", "version": 1}))
    return path


def test_a_prescribed_session_runs_fast_and_is_recorded_with_the_version_it_prints(record, installed, version):
    protocol = smoke_protocol(installed.home)
    assigned = installed.run_as_clinician(
        "assign", "--db", record, "--patient", DEMO_PATIENT, "--protocol", protocol.name
    )
    assert assigned.returncode == 0, assigned.stderr
    ran = installed.run("run", "--db", record, "--protocol", protocol.name, "--patient", DEMO_PATIENT, "--fast")
    assert ran.returncode == 0, ran.stderr
    assert re.search(r"^\s+1\s+straight-fist\s.*\byes\b", ran.stdout, flags=re.M), ran.stdout  # its pose reached

    export = ("export", "--db", record, "--patient", DEMO_PATIENT, "--format", "json", "-o", "after-run.json")
    assert installed.run_as_clinician(*export).returncode == 0
    document = json.loads((installed.home / "after-run.json").read_text())
    (smoke_version,) = [v["id"] for v in document["protocol_versions"] if v["name"] == "smoke"]
    (session,) = [s for s in document["sessions"] if s["protocol_version_id"] == smoke_version]
    assert session["status"] == "completed" and session["sample_count"] > 0
    assert session["software_version"] == version


#: Each export format: its file's name and what the file starts with (or holds) when it is that format.
FORMATS = {
    "csv": ("ann.zip", lambda path: zipfile.is_zipfile(path)),
    "json": (
        "ann.json",
        lambda path: [p["identifier"] for p in json.loads(path.read_text())["patient"]] == [DEMO_PATIENT],
    ),
    "fhir": ("ann.fhir.json", lambda path: json.loads(path.read_text())["resourceType"] == "Bundle"),
    "report": ("ann.pdf", lambda path: path.read_bytes().startswith(b"%PDF-")),
    "ics": ("ann.ics", lambda path: path.read_text().startswith("BEGIN:VCALENDAR")),
}


def test_every_export_format_writes_its_file(record, installed):
    """All at once, as five clinicians might: each waits for the record's lock in turn if it must."""
    export = [str(installed.exe), "export", "--db", record, "--patient", DEMO_PATIENT]
    login = ["--clinician", DEMO_CLINICIAN, "--passphrase-stdin"]
    passphrase = installed.home / "passphrase.txt"  # each one's piped in at once, none waits for a prompt
    passphrase.write_text(DEMO_PASSPHRASE + "\n")
    with contextlib.ExitStack() as files:
        started = {
            kind: subprocess.Popen(
                [*export, "--format", kind, "-o", name, *login],
                cwd=installed.home,
                stdin=files.enter_context(passphrase.open()),
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for kind, (name, _) in FORMATS.items()
        }
        for kind, process in started.items():
            out, err = process.communicate(timeout=HANG_S)
            name, is_that_format = FORMATS[kind]
            assert (process.returncode, err) == (0, ""), (kind, err)
            assert name in out and is_that_format(installed.home / name), (kind, out)


def test_the_clinic_server_serves_and_answers_its_version(installed, version):
    port, log = free_port(), installed.home / "server.log"
    server = subprocess.Popen(
        [
            str(installed.exe),
            "server",
            "--db",
            f"sqlite:///{installed.home / 'clinic.db'}",
            "--listen",
            f"127.0.0.1:{port}",
            "--log",
            str(log),
        ],
        cwd=installed.home,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for_log(log, f"serving http://127.0.0.1:{port}", server)
        answer = httpx.get(f"http://127.0.0.1:{port}/v1/version", timeout=HANG_S)
        assert answer.status_code == 200, answer.text
        assert answer.json() == {
            "software_version": version,
            "schema_revision": head_revision(),
        }
        assert (
            httpx.get(f"http://127.0.0.1:{port}/v1/prescriptions", timeout=HANG_S).status_code == 401
        )  # needs a token
    finally:
        server.send_signal(signal.SIGTERM)
        server.communicate(timeout=HANG_S)
    assert server.returncode == 0


def test_rig_emulate_prints_its_device_and_serves_it(installed):
    emulator = subprocess.Popen(
        [str(installed.exe), "rig", "emulate"],
        cwd=installed.home,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        device = emulator.stdout.readline().strip()
        assert re.fullmatch(r"/dev/pts/\d+", device), (
            device,
            emulator.stderr.read() if emulator.poll() is not None else "",
        )
        checked = installed.run("rig", "check", "--port", device, "--readings", "1")
        assert checked.returncode == 0, checked.stderr
        assert "firmware" in checked.stdout, checked.stdout
    finally:
        emulator.send_signal(signal.SIGTERM)
        emulator.communicate(timeout=HANG_S)
    assert emulator.returncode == 0
