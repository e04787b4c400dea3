"""Prescription integrity: canonical forms, Ed25519 signatures, and private keys sealed by a passphrase.

Pure functions over data (docs/security.md): db/ stores keys and signatures, db/prescriptions.py
says what is signed. A signature covers the canonical JSON of a statement (sorted keys, no
spaces, UTF-8) under a domain tag naming its kind, so a signature over one kind of statement
(an assignment) is never valid for another (a key's trust). A private key is kept only sealed:
AES-256-GCM under a key derived from the clinician's passphrase with scrypt (a random salt and
nonce each time), so the record alone cannot sign.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import os
from collections.abc import Mapping
from typing import Any

from cryptography.exceptions import InvalidSignature, InvalidTag
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from cryptography.hazmat.primitives.ciphers.aead import AESGCM

#: The kinds of signed statement; each is its own domain.
KINDS = frozenset({"protocol-version", "assignment", "key-trust", "prescription-sequence"})
_DOMAIN = "exo-session/{kind}/v1\n"
#: scrypt parameters of a sealed key (as the passphrase hash's: about 32 MiB and a tenth of a second).
SEAL_N, SEAL_R, SEAL_P = 2**15, 8, 1
_MAXMEM = 64 * 1024 * 1024
_SEAL_SCHEME = "scrypt-aes256gcm"


class SigningError(ValueError):
    """A key that cannot be used: the wrong passphrase, or a damaged sealed key."""


def canonical_bytes(kind: str, statement: Mapping[str, Any]) -> bytes:
    """The bytes a signature covers: the domain tag, then the statement's canonical JSON."""
    if kind not in KINDS:
        raise ValueError(f"unknown statement kind {kind!r}")
    body = json.dumps(statement, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    return (_DOMAIN.format(kind=kind) + body).encode("utf-8")


def _b64(raw: bytes) -> str:
    return base64.b64encode(raw).decode("ascii")


def _unb64(text: str) -> bytes:
    return base64.b64decode(text.encode("ascii"), validate=True)


def public_key_text(private_key: Ed25519PrivateKey) -> str:
    """The public key as stored: its 32 raw bytes, base64."""
    raw = private_key.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return _b64(raw)


def new_private_key() -> Ed25519PrivateKey:
    return Ed25519PrivateKey.generate()


def sign(private_key: Ed25519PrivateKey, kind: str, statement: Mapping[str, Any]) -> str:
    return _b64(private_key.sign(canonical_bytes(kind, statement)))


def verify(public_key: str, kind: str, statement: Mapping[str, Any], signature: str | None) -> bool:
    """True only when `signature` is `public_key`'s over this statement; anything malformed is False."""
    if not signature or not public_key:
        return False
    try:
        key = Ed25519PublicKey.from_public_bytes(_unb64(public_key))
        key.verify(_unb64(signature), canonical_bytes(kind, statement))
    except (InvalidSignature, ValueError, TypeError, binascii.Error, UnicodeEncodeError):
        return False
    return True


def _seal_key(passphrase: str, salt: bytes, n: int, r: int, p: int) -> bytes:
    return hashlib.scrypt(passphrase.encode("utf-8"), salt=salt, n=n, r=r, p=p, maxmem=_MAXMEM, dklen=32)


def seal(private_key: Ed25519PrivateKey, passphrase: str, bound_to: str) -> str:
    """The private key encrypted under `passphrase`; `bound_to` (the clinician's ID) is authenticated
    with it, so a sealed key copied onto another clinician's row does not open."""
    salt, nonce = os.urandom(16), os.urandom(12)
    raw = private_key.private_bytes(
        serialization.Encoding.Raw, serialization.PrivateFormat.Raw, serialization.NoEncryption()
    )
    sealed = AESGCM(_seal_key(passphrase, salt, SEAL_N, SEAL_R, SEAL_P)).encrypt(nonce, raw, bound_to.encode("utf-8"))
    return "$".join((_SEAL_SCHEME, str(SEAL_N), str(SEAL_R), str(SEAL_P), _b64(salt), _b64(nonce), _b64(sealed)))


def unseal(sealed: str | None, passphrase: str, bound_to: str) -> Ed25519PrivateKey:
    """The private key back; SigningError when the passphrase is wrong or the sealed key damaged."""
    try:
        scheme, n, r, p, salt, nonce, body = (sealed or "").split("$")
        if scheme != _SEAL_SCHEME:
            raise ValueError(scheme)
        key = _seal_key(passphrase, _unb64(salt), int(n), int(r), int(p))
        raw = AESGCM(key).decrypt(_unb64(nonce), _unb64(body), bound_to.encode("utf-8"))
        return Ed25519PrivateKey.from_private_bytes(raw)
    except (ValueError, TypeError, binascii.Error, InvalidTag):
        raise SigningError("the signing key does not open with this passphrase") from None
