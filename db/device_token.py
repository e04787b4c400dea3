"""The home's device token, kept out of the record: a file of its owner's alone beside it.

Whoever holds the token pulls the patient's prescriptions from the clinic and pushes sessions
in the patient's name, so it is kept where only the record's owner (and the programs they run)
can read it, and where no backup (`db backup` copies the database) or export (it reads the
tables) takes it along: a file, 0600 from its first byte, beside a SQLite record
(`RECORD.device-token`), in the data folder for a PostgreSQL one. A record moved or copied to
another computer without it is enrolled again (README, docs/security.md says why not the OS
keyring).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from sqlalchemy.engine import URL, make_url

from db.engine import make_private_folder, private_data_dir
from db.errors import DatabaseUnavailableError
from db.record_files import TOKEN_SUFFIX
from protocols.atomic_write import write_atomically


def token_file(url: str | URL) -> Path:
    """Where the device token of the record at `url` is kept."""
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite" and parsed.database:
        database = Path(parsed.database).expanduser().resolve()
        return database.with_name(database.name + TOKEN_SUFFIX)
    where = parsed.render_as_string(hide_password=True)
    return private_data_dir() / "tokens" / f"{hashlib.sha256(where.encode('utf-8')).hexdigest()[:16]}{TOKEN_SUFFIX}"


def save_token(url: str | URL, token: str) -> Path:
    """Keep `token` as the device token of the record at `url` (0600 from the first byte, written whole)."""
    path = token_file(url)
    make_private_folder(path.parent)
    return write_atomically(path, lambda out: out.write(token.encode("utf-8")), private=True)


def load_token(url: str | URL) -> str | None:
    """The device token of the record at `url`; None when its file is not there (or empty)."""
    path = token_file(url)
    try:
        token = path.read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as error:
        reason = error.strerror if isinstance(error, OSError) else "not a token"
        raise DatabaseUnavailableError(f"cannot read this record's device token {path}: {reason}") from None
    return token or None
