"""The protocols shipped with the program, as TOML files inside the package (protocols/builtin)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from protocols.errors import ProtocolError
from protocols.files import load_protocol_file, parse_protocol_toml
from protocols.models import Protocol

_FOLDER = resources.files("protocols") / "builtin"


def list_builtin_protocols() -> list[str]:
    return sorted(entry.name.removesuffix(".toml") for entry in _FOLDER.iterdir() if entry.name.endswith(".toml"))


def load_builtin_protocol(name: str) -> Protocol:
    if name not in list_builtin_protocols():
        raise ProtocolError(
            name, None, f"no built-in protocol of that name; built-ins: {', '.join(list_builtin_protocols())}"
        )
    entry = _FOLDER / f"{name}.toml"
    return parse_protocol_toml(entry.read_text(encoding="utf-8"), f"built-in {name}")


def resolve_protocol(name_or_path: str) -> Protocol:
    """A built-in by name, else the protocol file at that path."""
    if name_or_path in list_builtin_protocols():
        return load_builtin_protocol(name_or_path)
    if Path(name_or_path).exists():
        return load_protocol_file(name_or_path)
    raise ProtocolError(
        name_or_path,
        None,
        f"no built-in protocol and no file of that name; built-ins: {', '.join(list_builtin_protocols())}",
    )
