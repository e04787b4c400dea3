"""Addresses the server listens on and the client talks to; no HTTP library, so the parser may import it."""

from __future__ import annotations

import argparse
import ipaddress


def is_loopback(host: str) -> bool:
    """This machine only (127.0.0.0/8, ::1, localhost): the one place plain HTTP is allowed."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def listen_address(text: str) -> tuple[str, int]:
    """HOST:PORT, [IPv6]:PORT (argparse type): the port from 1 to 65535."""
    host, colon, port = text.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not colon or not host or not port.isdigit() or not 1 <= int(port) <= 65535 or any(c.isspace() for c in host):
        raise argparse.ArgumentTypeError(
            f"expected HOST:PORT with a port from 1 to 65535, e.g. 0.0.0.0:8443 or 127.0.0.1:8443, got {text!r}"
        )
    return host, int(port)


def server_url_problem(text: str) -> str | None:
    """Why `text` is not a clinic server's base URL (https, or http to loopback only), or None."""
    from urllib.parse import urlsplit

    if not text.isprintable() or any(c.isspace() for c in text):
        return "expected a URL such as https://clinic.example:8443"
    try:
        parts = urlsplit(text)
    except ValueError:  # "Invalid IPv6 URL": a '[' never closed
        return "expected https://HOST[:PORT], an IPv6 host in brackets such as https://[::1]:8443"
    try:
        host, _port = parts.hostname, parts.port
    except ValueError:
        return "the port is not a number from 0 to 65535"
    if parts.scheme not in ("https", "http") or not host:
        return "expected https://HOST[:PORT]"
    if parts.username or parts.password or parts.query or parts.fragment:
        return "expected https://HOST[:PORT][/PATH], without a user, query or fragment"
    if parts.scheme == "http" and not is_loopback(host):
        return "plain http only to this machine (loopback); a clinic's server is https"
    return None


def server_url(text: str) -> str:
    """A clinic server's base URL (argparse type), without a trailing slash."""
    problem = server_url_problem(text)
    if problem:
        raise argparse.ArgumentTypeError(f"{problem}, got {text!r}")
    return text.rstrip("/")
