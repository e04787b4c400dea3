"""A batch of sample chunks as one binary body (POST /v1/sessions/{id}/chunks; docs/server.md).

The blobs go as they are, not as base64 in JSON: a body is the chunk bytes and about 5 % more,
so a batch's size on the wire is what the sender counts, and what the server's body limit
counts. Layout: MAGIC, then the header's length (4 bytes, big-endian), then the header, then the
blobs in the header's order. The header is JSON by column, zlib-compressed:
`{"seq": [...], "length": [...], "meta": {"t_start_s": [...], ...}}`, one value per chunk in each
list (by column, the channel names repeated chunk after chunk compress to nothing, and the
numbers to less than by chunk: 4.6 % of the chunks' bytes against 6.2 % on a recorded session).
Both the home client (encode) and the clinic server (decode) use this module; what a chunk's
seq, meta and data must be is checked where the chunks are staged (clinic_receive.py).
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from collections.abc import Iterable
from typing import Any

from db.sync.wire import MAX_CHUNKS_PER_BATCH, MAX_SEQ, BundleRefused, ChunkRecord

MEDIA_TYPE = "application/vnd.exo-session.chunks"
MAGIC = b"exo-chunks/1\n"
_LENGTH = struct.Struct(">I")
#: The decompressed header's limit: a body cannot make the server inflate more than this.
MAX_HEADER_BYTES = MAX_CHUNKS_PER_BATCH * 1024
#: A body's fixed part besides its chunks' framed sizes: the magic, the length, the header's brackets
#: by column and zlib's own bytes (a few per 16 KiB even of text it cannot shrink).
FRAME_OVERHEAD = len(MAGIC) + _LENGTH.size + 1024


def _json(value: Any) -> str:
    return json.dumps(value, separators=(",", ":"))


def framed_size(chunk: ChunkRecord) -> int:
    """At most what `chunk` adds to a body: its bytes, and its seq, length and meta as JSON with their
    names (which the header by column has once only), uncompressed. A batch whose chunks' framed sizes
    sum to N is a body of at most N + FRAME_OVERHEAD."""
    return len(chunk.data) + len(_json({"seq": chunk.seq, "length": len(chunk.data), "meta": chunk.meta})) + 1


def encode_chunks(chunks: Iterable[ChunkRecord]) -> bytes:
    """The chunks (all with the same meta columns, as a session's are) as one body."""
    chunks = list(chunks)
    columns = list(chunks[0].meta) if chunks else []
    header = {
        "seq": [c.seq for c in chunks],
        "length": [len(c.data) for c in chunks],
        "meta": {name: [c.meta[name] for c in chunks] for name in columns},
    }
    packed = zlib.compress(_json(header).encode())
    return b"".join([MAGIC, _LENGTH.pack(len(packed)), packed, *(c.data for c in chunks)])


def decode_chunks(body: bytes) -> list[ChunkRecord]:
    """The chunks of a body as `encode_chunks` wrote it; BundleRefused naming the part that is wrong.

    Only the framing is checked here (each seq once, lengths that add up to the body, one value of
    each column per chunk); the chunks' columns are checked where they are staged."""
    if not body.startswith(MAGIC):
        raise BundleRefused(f"chunks body: expected {MEDIA_TYPE} (it begins {MAGIC!r})")
    start = len(MAGIC) + _LENGTH.size
    if len(body) < start:
        raise BundleRefused("chunks body: it ends before its header's length")
    (header_length,) = _LENGTH.unpack_from(body, len(MAGIC))
    if header_length > len(body) - start:
        raise BundleRefused(f"chunks header: {header_length} bytes said, the body has {len(body) - start} left")
    inflate = zlib.decompressobj()
    try:
        text = inflate.decompress(body[start : start + header_length], MAX_HEADER_BYTES)
        whole = inflate.eof and not inflate.unconsumed_tail
        header = json.loads(text, parse_constant=_no_constant) if whole else None
    except (zlib.error, UnicodeDecodeError, ValueError, RecursionError):
        raise BundleRefused("chunks header: not zlib-compressed JSON") from None
    if not whole:
        raise BundleRefused(f"chunks header: over {MAX_HEADER_BYTES} bytes inflated, or cut short")
    seqs, lengths, meta = _columns(header)
    at, chunks, seen = start + header_length, [], set()
    for i, (seq, length) in enumerate(zip(seqs, lengths, strict=True)):
        where = f"chunks[{i}]"
        if not isinstance(seq, int) or isinstance(seq, bool) or not 0 <= seq < MAX_SEQ:
            raise BundleRefused(f"{where}.seq: expected a whole number from 0 to {MAX_SEQ - 1}")
        if seq in seen:
            raise BundleRefused(f"{where}.seq: {seq} is in this batch twice")
        if not isinstance(length, int) or isinstance(length, bool) or length < 1:
            raise BundleRefused(f"{where}.length: expected a whole number of bytes, at least 1")
        if at + length > len(body):
            raise BundleRefused(f"{where}.length: {length} bytes, but the body ends before them")
        seen.add(seq)
        chunks.append(ChunkRecord(seq, {name: values[i] for name, values in meta.items()}, body[at : at + length]))
        at += length
    if at != len(body):
        raise BundleRefused(f"chunks body: {len(body) - at} bytes after the last chunk")
    return chunks


def _columns(header: Any) -> tuple[list[Any], list[Any], dict[str, list[Any]]]:
    """The header's columns, each a list of one value per chunk; BundleRefused naming what is wrong."""
    if not isinstance(header, dict) or set(header) != {"seq", "length", "meta"}:
        raise BundleRefused("chunks header: expected an object of seq, length and meta")
    seqs, lengths, meta = header["seq"], header["length"], header["meta"]
    if not isinstance(seqs, list) or not 1 <= len(seqs) <= MAX_CHUNKS_PER_BATCH:
        raise BundleRefused(f"chunks header seq: expected a list of 1 to {MAX_CHUNKS_PER_BATCH} seqs")
    if not isinstance(lengths, list) or len(lengths) != len(seqs):
        raise BundleRefused(f"chunks header length: expected a list of {len(seqs)} lengths, one per seq")
    if not isinstance(meta, dict):
        raise BundleRefused("chunks header meta: expected an object of columns")
    for name, values in meta.items():
        if not isinstance(values, list) or len(values) != len(seqs):
            raise BundleRefused(f"chunks header meta {ascii(name)[:60]}: expected a list of {len(seqs)} values")
        for i, value in enumerate(values):
            if not (value is None or isinstance(value, (int, float, str))) or (
                isinstance(value, float) and not math.isfinite(value)
            ):
                raise BundleRefused(f"chunks[{i}].meta {ascii(name)[:60]}: expected a finite number or text")
    return seqs, lengths, meta


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not a JSON number")
