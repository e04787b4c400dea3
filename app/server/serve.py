"""The clinic server under uvicorn, with TLS: `exo-session server` (docs/server.md).

HTTPS always; plain HTTP only on a loopback address (tests, or a TLS proxy on the same
machine). The certificate and key are loaded once before listening, so a wrong file is one
line at start, not a failed handshake later. Stateless: several processes on one database
serve the same clinic (each with its own rate limits, kept in its memory).
"""

from __future__ import annotations

import os
import signal
import socket
import ssl
import stat
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TextIO

import uvicorn
from sqlalchemy.engine import Engine

from app.arguments import UsageError
from app.printable import printable
from app.server.addresses import is_loopback
from app.server.api import MAX_BODY_BYTES, RATE_PER_MINUTE, make_server_app
from app.server.housekeeping import housekeeping
from db.engine import tighten
from protocols.atomic_write import PRIVATE_MODE


def check_tls(host: str, certfile: Path | None, keyfile: Path | None, prog: str) -> None:
    """Refuse a server without TLS off loopback, or with a certificate and key that do not load."""
    if (certfile is None) != (keyfile is None):
        raise UsageError(f"{prog}: give both --tls-cert and --tls-key, or neither (loopback only)")
    if certfile is None or keyfile is None:
        if not is_loopback(host):
            raise UsageError(
                f"{prog}: --listen {host}: plain HTTP only on a loopback address; "
                "give --tls-cert FILE and --tls-key FILE to serve HTTPS"
            )
        return
    _refuse_an_open_key(keyfile, prog)
    try:
        ssl.create_default_context(ssl.Purpose.CLIENT_AUTH).load_cert_chain(certfile, keyfile)
    except FileNotFoundError as error:
        raise UsageError(f"{prog}: {error.filename}: no such file") from None
    except (ssl.SSLError, OSError) as error:
        raise UsageError(
            f"{prog}: --tls-cert {certfile} / --tls-key {keyfile}: not a certificate and its key "
            f"in PEM ({printable(getattr(error, 'reason', None) or error)})"
        ) from None


def _refuse_an_open_key(keyfile: Path, prog: str) -> None:
    """A private key that other accounts may read is no longer private: refused, as ssh refuses
    its keys, before it is used (they could read it and pose as the clinic's server)."""
    try:
        mode = stat.S_IMODE(keyfile.stat().st_mode)
    except OSError:
        return  # loading it says why it cannot be read
    if mode & 0o077:
        raise UsageError(
            f"{prog}: --tls-key {keyfile}: other accounts on this computer may read this private key "
            f"(mode {mode:o}): make it its owner's alone (chmod 600 {keyfile}) and start the server again"
        )


def server_config(
    app: Callable, host: str, port: int, certfile: Path | None = None, keyfile: Path | None = None
) -> uvicorn.Config:
    """uvicorn's configuration: h11, TLS when given, no access log of its own (the app logs each request)."""
    return uvicorn.Config(
        app,
        host=host,
        port=port,
        http="h11",
        lifespan="off",
        access_log=False,
        log_config=None,
        server_header=False,
        ssl_certfile=str(certfile) if certfile else None,
        ssl_keyfile=str(keyfile) if keyfile else None,
    )


@contextmanager
def _stopping_quietly(server: uvicorn.Server) -> Iterator[None]:
    """SIGINT and SIGTERM stop the server gracefully (uvicorn's own handlers), then the command ends
    with 0: uvicorn raises the signal again once stopped, and without this the process died of it.
    Until uvicorn installs its handlers, and after, the signal goes to the same `handle_exit`: one
    that came before it started (just after "serving" was said) stops it as it starts, instead of
    being dropped and leaving the server running."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = {sig: signal.signal(sig, server.handle_exit) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


def _private_log(path: Path) -> TextIO:
    """The request log opened to append, its owner's alone (0600) from the first line: it names
    devices, patients' sessions and addresses. An old one readable by others is tightened."""
    tighten([path], "the request log")
    descriptor = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, PRIVATE_MODE)
    return os.fdopen(descriptor, "a", encoding="utf-8")


class LogFile:
    """Each line to stderr, and appended to FILE too when one is given (flushed per line)."""

    def __init__(self, path: Path | None) -> None:
        self._file: TextIO | None = _private_log(path) if path else None

    def __call__(self, line: str) -> None:
        print(line, file=sys.stderr, flush=True)
        if self._file is not None:
            self._file.write(line + "\n")
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()


def serve(
    engine: Engine,
    host: str,
    port: int,
    certfile: Path | None,
    keyfile: Path | None,
    log_path: Path | None = None,
    *,
    prog: str = "exo-session server",
    max_body_bytes: int = MAX_BODY_BYTES,
    rate_per_minute: int = RATE_PER_MINUTE,
) -> None:
    """Serve the clinic's record on HOST:PORT until SIGINT or SIGTERM (uvicorn stops gracefully)."""
    check_tls(host, certfile, keyfile, prog)
    log = LogFile(log_path)
    try:
        app = make_server_app(engine, max_body_bytes=max_body_bytes, rate_per_minute=rate_per_minute, log=log)
        server = uvicorn.Server(server_config(app, host, port, certfile, keyfile))
        try:
            family = socket.AF_INET6 if ":" in host else socket.AF_INET
            sock = socket.socket(family, socket.SOCK_STREAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, port))
            sock.listen(2048)  # before "serving" is said: a client that hears it is queued, never refused
        except OSError as error:
            raise UsageError(f"{prog}: cannot listen on {host}:{port}: {error.strerror or error}") from None
        scheme = "https" if certfile else "http"
        shown = f"[{host}]" if ":" in host else host
        with _stopping_quietly(server):  # before "serving" is said: a signal from whoever heard it stops the server
            log(f"exo-session server: serving {scheme}://{shown}:{sock.getsockname()[1]} (Ctrl-C stops)")
            with housekeeping(engine, log):
                server.run(sockets=[sock])
        log("exo-session server: stopped")
    finally:
        log.close()
