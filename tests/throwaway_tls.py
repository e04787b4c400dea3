"""A throwaway CA and a 127.0.0.1 server certificate (trustme), and a free local port: what the
sync tests (tests/app/clinic_world.py) and the sync benchmark (bench/sync_load.py) serve with.
No pytest here, so the benchmark can use it too."""

from __future__ import annotations

import socket
from dataclasses import dataclass
from pathlib import Path

import trustme


@dataclass(frozen=True)
class Tls:
    ca_file: Path
    cert_file: Path
    key_file: Path

    @property
    def ca_pem(self) -> str:
        return self.ca_file.read_text()


def make_tls(folder: Path) -> Tls:
    """A new CA and its certificate for 127.0.0.1 and localhost, written into `folder`."""
    ca = trustme.CA()
    cert = ca.issue_cert("127.0.0.1", "localhost")
    tls = Tls(folder / "ca.pem", folder / "server.pem", folder / "server.key")
    ca.cert_pem.write_to_path(str(tls.ca_file))
    cert.private_key_and_cert_chain_pem.write_to_path(str(tls.cert_file))
    cert.private_key_pem.write_to_path(str(tls.key_file))
    return tls


def free_port() -> int:
    """A port nothing listens on now (bound and closed)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])
