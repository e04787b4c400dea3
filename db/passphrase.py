"""A clinician's passphrase: a salted, deliberately slow scrypt hash, never the passphrase.

Stored on the clinician's row (`clinicians.passphrase_hash`, migration 0002) as
`scrypt$<n>$<r>$<p>$<salt, base64>$<hash, base64>`: a random 16-byte salt per clinician,
scrypt with n = 2**15, r = 8, p = 1 (about 32 MiB and a tenth of a second per try, so
guessing is slow), a 32-byte key, compared in constant time with hmac.compare_digest. The
parameters travel with the hash, so they can be raised later without locking anyone out.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import os

SCRYPT_N = 2**15
SCRYPT_R = 8
SCRYPT_P = 1
SALT_BYTES = 16
KEY_BYTES = 32
#: The shortest passphrase accepted when one is set.
MIN_LENGTH = 8
_MAXMEM = 64 * 1024 * 1024


def _derive(passphrase: str, salt: bytes, n: int, r: int, p: int) -> bytes:
    return hashlib.scrypt(passphrase.encode("utf-8"), salt=salt, n=n, r=r, p=p, maxmem=_MAXMEM, dklen=KEY_BYTES)


def check_new_passphrase(passphrase: str, repeated: str) -> str | None:
    """Why a new passphrase cannot be used (one line), or None."""
    if len(passphrase) < MIN_LENGTH:
        return f"use at least {MIN_LENGTH} characters"
    if passphrase != repeated:
        return "the two passphrases differ"
    return None


def hash_passphrase(passphrase: str, salt: bytes | None = None) -> str:
    salt = salt if salt is not None else os.urandom(SALT_BYTES)
    key = _derive(passphrase, salt, SCRYPT_N, SCRYPT_R, SCRYPT_P)
    encode = lambda raw: base64.b64encode(raw).decode("ascii")  # noqa: E731
    return f"scrypt${SCRYPT_N}${SCRYPT_R}${SCRYPT_P}${encode(salt)}${encode(key)}"


def verify_passphrase(passphrase: str, stored: str | None) -> bool:
    """True only when `passphrase` gives the stored hash; a missing or malformed hash is False."""
    if not stored:  # checked against a hash of today's cost, so an unknown clinician takes as long as a known one
        verify_passphrase(passphrase, f"scrypt${SCRYPT_N}${SCRYPT_R}${SCRYPT_P}${'A' * 22}==${'A' * 43}=")
        return False
    try:
        scheme, n, r, p, salt, key = stored.split("$")
        if scheme != "scrypt":
            return False
        expected = base64.b64decode(key, validate=True)
        actual = _derive(passphrase, base64.b64decode(salt, validate=True), int(n), int(r), int(p))
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(actual, expected)
