"""`exo-session server`, `device`, `enrol` and `sync` as a user runs them (tests/cli.py runs them in this
process; the server itself once as a real process, since its start, TLS, log and SIGTERM are the point)."""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from sqlalchemy import text

from tests.app import clinic_world, clinician_records
from tests.app.clinic_world import HANG_S, PATIENT_A, start_server_process
from tests.app.clinician_records import JANE_PASSPHRASE
from tests.cli import run_cli, run_signed
from tests.throwaway_tls import free_port

jane_template = clinician_records.jane_template
ROOT = Path(__file__).resolve().parents[2]


def one_line(result, code: int, *words: str) -> str:
    assert result.returncode == code, result.stderr + result.stdout
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def new_home(migrated_template, tmp_path) -> str:
    shutil.copyfile(migrated_template, tmp_path / "new-home.db")
    return f"sqlite:///{tmp_path / 'new-home.db'}"


def url_of(engine) -> str:
    return engine.url.render_as_string(hide_password=False)


# --- exo-session server: what it refuses before listening -----------------------------------------


def test_the_server_refuses_plain_http_off_loopback_and_a_bad_certificate(capsys, tmp_path, tls, new_home):
    one_line(
        run_cli(capsys, "server", "--listen", "0.0.0.0:8443", "--db", new_home), 2, "plain HTTP only on a loopback"
    )
    one_line(
        run_cli(capsys, "server", "--listen", "0.0.0.0:8443", "--tls-cert", tls.cert_file, "--db", new_home),
        2,
        "both --tls-cert and --tls-key",
    )
    not_pem = tmp_path / "cert.txt"
    not_pem.write_text("not a certificate\n")
    one_line(
        run_cli(
            capsys, "server", "--listen", "0.0.0.0:8443", "--tls-cert", not_pem, "--tls-key", not_pem, "--db", new_home
        ),
        2,
        "not a certificate and its key",
    )
    one_line(
        run_cli(
            capsys, "server", "--listen", "0.0.0.0:8443", "--tls-cert", tmp_path / "none.pem", "--tls-key", tls.key_file
        ),
        2,
        "none.pem: No such file or directory",
    )
    one_line(run_cli(capsys, "server", "--listen", "8443", "--db", new_home), 2, "--listen", "HOST:PORT")
    one_line(run_cli(capsys, "server", "--listen", "127.0.0.1:99999", "--db", new_home), 2, "port from 1 to 65535")


def test_a_clinic_and_a_home_from_the_command_line(
    capsys, world_template, tls, new_home, short_protocol_file, tmp_path
):
    """A clinician makes a code, the home enrols and syncs, a session goes up, the device is revoked:
    all through `exo-session`, against `exo-session server` running as its own process over TLS."""
    clinic_file = tmp_path / "clinic.db"
    shutil.copyfile(world_template.clinic, clinic_file)
    clinic = f"sqlite:///{clinic_file}"
    port, log = free_port(), tmp_path / "server.log"
    server = start_server_process(clinic, port, tls, log)
    try:
        made = run_signed(capsys, JANE_PASSPHRASE, "device", "enrol-code", "--patient", PATIENT_A, "--db", clinic)
        assert made.returncode == 0, made.stderr
        code = re.search(r"enrolment code for patient pat-a: (\S+)", made.stdout).group(1)
        assert "single use, expires" in made.stdout

        url = f"https://127.0.0.1:{port}"
        enrolled = run_cli(
            capsys,
            "enrol",
            "--server",
            url,
            "--code",
            code,
            "--ca-file",
            tls.ca_file,
            "--label",
            "den pc",
            "--db",
            new_home,
        )
        assert enrolled.returncode == 0, enrolled.stderr
        assert enrolled.stdout.splitlines() == [
            f"enrolled this device with {url} for patient pat-a",
            "no new sessions to sync, prescriptions updated (1 prescription, 1 protocol version, the profile)",
        ]
        reused = run_cli(capsys, "enrol", "--server", url, "--code", code, "--ca-file", tls.ca_file, "--db", new_home)
        one_line(reused, 2, "refused", "wrong, expired or used")

        assert run_cli(capsys, "sync", "--db", new_home).stdout == "no new sessions to sync, prescriptions up to date\n"
        ran = run_cli(
            capsys, "run", "--protocol", short_protocol_file, "--fast", "--patient", PATIENT_A, "--db", new_home
        )
        assert ran.returncode == 0, ran.stderr
        synced = run_cli(capsys, "sync", "--db", new_home)
        assert (synced.returncode, synced.stdout) == (0, "synced 1 session, prescriptions up to date\n")

        listed = json.loads(run_cli(capsys, "device", "list", "--patient", PATIENT_A, "--json", "--db", clinic).stdout)
        den = next(d for d in listed["devices"] if d["label"] == "den pc")
        assert den["state"] == "active" and den["last_push_at"] and den["enrolled_by"] == clinician_records.JANE
        table = run_cli(capsys, "device", "list", "--db", clinic).stdout
        assert "den pc" in table and "pat-b" in table
        header, *rows = table.splitlines()
        den_row = next(row for row in rows if row.endswith("den pc"))
        times = re.findall(r"\d{4}-\d\d-\d\d \d\d:\d\d [+-]\d{4}", den_row)
        assert "last push" in header and len(times) == 3  # enrolled, last seen, last push
        assert header.index("state") == den_row.index("active")  # the columns line up

        revoked = run_signed(capsys, JANE_PASSPHRASE, "device", "revoke", str(den["id"]), "--db", clinic)
        assert revoked.returncode == 0 and f"revoked device {den['id']}" in revoked.stdout
        one_line(
            run_cli(capsys, "sync", "--db", new_home), 1, "this device was revoked by the clinic: ask your therapist"
        )
    finally:
        server.send_signal(signal.SIGTERM)
        _, stderr = server.communicate(timeout=HANG_S)
    assert server.returncode == 0, stderr
    logged = log.read_text().splitlines()
    assert logged[-1] == "exo-session server: stopped"
    requests = [line for line in logged if " /v1/" in line]
    assert any(" POST /v1/enrol 201 " in line for line in requests)
    assert any(" POST /v1/enrol 403 " in line for line in requests)
    assert any(" PUT /v1/sessions/" in line and " 201 " in line for line in requests)
    assert requests[-1].split()[2:5] == ["GET", "/v1/prescriptions", "401"]
    assert "Traceback" not in stderr and stderr.count("\n") == len(logged)  # stderr has the same lines


# --- in this process, against the test's server ----------------------------------------------------


def test_sync_says_in_one_line_when_the_server_is_unreachable_and_when_the_record_is_not_enrolled(
    world, capsys, new_home
):
    home = url_of(world.home_a)
    with world.home_a.begin() as c:
        c.execute(text("UPDATE clinic_link SET server_url = 'https://127.0.0.1:1'"))
    line = one_line(run_cli(capsys, "sync", "--db", home), 1, "server unreachable: ", "(will retry at the next sync)")
    assert line.startswith("exo-session sync: ")
    one_line(run_cli(capsys, "sync", "--db", new_home), 2, "not enrolled with a clinic", "exo-session enrol")


def test_enrol_refuses_a_bad_url_a_wrong_code_and_an_unreachable_server_in_one_line(world, capsys, new_home, tls):
    one_line(
        run_cli(capsys, "enrol", "--server", "http://clinic.example", "--code", "X", "--db", new_home),
        2,
        "plain http only",
    )
    one_line(
        run_cli(capsys, "enrol", "--server", "ftp://clinic.example", "--code", "X", "--db", new_home), 2, "https://HOST"
    )
    one_line(  # urllib's own "Invalid IPv6 URL" is not argparse's "invalid server_url value"
        run_cli(capsys, "enrol", "--server", "https://[::1", "--code", "X", "--db", new_home),
        2,
        "IPv6 host in brackets",
    )
    wrong = run_cli(
        capsys,
        "enrol",
        "--server",
        world.server.url,
        "--code",
        "0000-0000-0000-0000",
        "--ca-file",
        tls.ca_file,
        "--db",
        new_home,
    )
    one_line(wrong, 2, "the clinic refused the enrolment", "HTTP 403")
    no_pem = run_cli(
        capsys, "enrol", "--server", world.server.url, "--code", "X", "--ca-file", tls.key_file, "--db", new_home
    )
    one_line(no_pem, 2, "--ca-file", "CA certificate in PEM")
    away = run_cli(capsys, "enrol", "--server", "https://127.0.0.1:1", "--code", "X", "--db", new_home)
    one_line(away, 1, "cannot reach https://127.0.0.1:1")


def test_a_home_with_another_patients_sessions_is_not_enrolled(world, capsys, tls):
    """pat-b's home record asked to enrol with pat-a's code: refused, the link unchanged."""
    code = clinic_world.code_for(world.clinic, PATIENT_A)
    refused = run_cli(
        capsys,
        "enrol",
        "--server",
        world.server.url,
        "--code",
        code,
        "--ca-file",
        tls.ca_file,
        "--db",
        url_of(world.home_b),
    )
    one_line(refused, 2, "holds sessions of patient pat-b", "ask the clinic for a new one")
    with world.home_b.connect() as c:
        assert c.scalar(text("SELECT patient_identifier FROM clinic_link")) == "pat-b"


def test_device_commands_name_an_unknown_patient_or_device_before_asking_a_passphrase(world, capsys):
    clinic = url_of(world.clinic)
    one_line(run_cli(capsys, "device", "enrol-code", "--patient", "nobody", "--db", clinic), 2, "nobody")
    one_line(run_cli(capsys, "device", "revoke", "999", "--db", clinic), 2, "device 999: no such device")
    one_line(run_cli(capsys, "device", "list", "--patient", "nobody", "--db", clinic), 2, "nobody")
    one_line(run_cli(capsys, "device", "revoke", "0", "--db", clinic), 2, "from 1 to")
    one_line(run_cli(capsys, "device"), 2, "choose one of enrol-code, list, revoke")


def test_building_the_parser_imports_no_http_library():
    probe = (
        "import sys; import app.cli; app.cli.build_parser(); "
        "print([m for m in ('starlette', 'uvicorn', 'httpx', 'ssl') if m in sys.modules])"
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, check=True)
    assert result.stdout.strip() == "[]"
