"""Protocol files: TOML read with tomllib, written with tomli-w; every failure one line.

A file round-trips exactly: `parse_protocol_toml(protocol_to_toml(p)) == p`, and writing
the result again gives the same text.
"""

from __future__ import annotations

import os
import re
import stat
import tomllib
from typing import Any

import tomli_w
from pydantic import ValidationError

from protocols.errors import ProtocolError
from protocols.models import Protocol

_TOML_POSITION = re.compile(r"\s*\(at (line \d+, column \d+|end of document)\)\s*$")
#: No protocol file comes near this (the longest possible one, with comments, is a few KiB); more
#: is not a protocol, and is not read.
MAX_FILE_BYTES = 1024 * 1024


def validate_protocol(data: Any, source: str) -> Protocol:
    """A protocol from already-parsed data (a TOML table, a JSON object, a database row)."""
    try:
        return Protocol.model_validate(data)
    except ValidationError as error:
        raise ProtocolError.from_validation_error(source, error, Protocol) from None


def parse_protocol_toml(text: str, source: str) -> Protocol:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        message = str(error)
        position = _TOML_POSITION.search(message)
        where = position.group(1) if position else None
        raise ProtocolError(source, where, f"TOML syntax error: {_TOML_POSITION.sub('', message)}") from None
    except RecursionError:  # tomllib parses nested arrays and tables by recursion
        raise ProtocolError(
            source,
            None,
            "nested too deeply to be a protocol (arrays or tables inside each other hundreds of levels deep)",
        ) from None
    return validate_protocol(data, source)


def load_protocol_file(path: str | os.PathLike[str]) -> Protocol:
    source = str(path)
    try:
        raw = _read_regular_file(path, source)
    except FileNotFoundError:
        raise ProtocolError(source, None, "no such file") from None
    except IsADirectoryError:
        raise ProtocolError(source, None, "is a folder, expected a protocol file (.toml)") from None
    except OSError as error:
        raise ProtocolError(source, None, f"cannot read: {error.strerror or error}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as error:
        line = raw.count(b"\n", 0, error.start) + 1
        raise ProtocolError(
            source, f"line {line}", f"not UTF-8 text (byte 0x{raw[error.start]:02x}); save the file as UTF-8"
        ) from None
    return parse_protocol_toml(text, source)


def _read_regular_file(path: str | os.PathLike[str], source: str) -> bytes:
    """The file's bytes, if it is a regular file of at most MAX_FILE_BYTES.

    Opened without blocking, so a FIFO with no writer is refused at once rather than waited on;
    a device (/dev/zero never ends) or a FIFO is refused before a byte is read.
    """
    descriptor = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    with os.fdopen(descriptor, "rb") as file:
        mode = os.fstat(file.fileno()).st_mode
        if stat.S_ISDIR(mode):
            raise IsADirectoryError(path)
        if not stat.S_ISREG(mode):
            raise ProtocolError(
                source, None, "not a regular file (a device, FIFO or socket); expected a protocol file (.toml)"
            )
        raw = file.read(MAX_FILE_BYTES + 1)
    if len(raw) > MAX_FILE_BYTES:
        raise ProtocolError(
            source, None, f"larger than {MAX_FILE_BYTES // (1024 * 1024)} MiB, too large to be a protocol file"
        )
    return raw


def protocol_to_toml(protocol: Protocol) -> str:
    """The protocol as TOML; whole-number floats are written as integers (`hold_s = 5`)."""
    return tomli_w.dumps(_plain(protocol.model_dump(exclude_none=True)))


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(item) for item in value]
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value
