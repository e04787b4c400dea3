"""A batch of sample chunks as one binary body (POST /v1/sessions/{id}/chunks; docs/server.md).

The blobs go as they are, not as base64 in JSON: a body is the chunk bytes and about 3 % more,
so a batch's size on the wire is what the sender counts, and what the server's body limit
counts. Layout: MAGIC, then the header's length (4 bytes, big-endian), then the header (the
JSON list of each chunk's `{"seq", "length", "meta"}`, zlib-compressed: the same keys and
channel names chunk after chunk compress to little), then the blobs in the header's order.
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

from db.sync.wire import MAX_SEQ, BundleRefused, ChunkRecord

MEDIA_TYPE = "application/vnd.exo-session.chunks"
MAGIC = b"exo-chunks/1\n"
_LENGTH = struct.Struct(">I")
MAX_CHUNKS_PER_BATCH = 4096
#: The decompressed header's limit: a body cannot make the server inflate more than this.
MAX_HEADER_BYTES = MAX_CHUNKS_PER_BATCH * 1024
#: A body's fixed part besides its chunks: the magic, the length, zlib's own few bytes.
FRAME_OVERHEAD = len(MAGIC) + _LENGTH.size + 64


def _entry(chunk: ChunkRecord) -> dict[str, Any]:
    return {"seq": chunk.seq, "length": len(chunk.data), "meta": chunk.meta}


def framed_size(chunk: ChunkRecord) -> int:
    """At most what `chunk` adds to a body: its bytes and its header entry uncompressed (zlib only shrinks
    such text). A batch whose chunks' framed sizes sum to N is a body of at most N + FRAME_OVERHEAD."""
    return len(chunk.data) + len(json.dumps(_entry(chunk), separators=(",", ":"))) + 1


def encode_chunks(chunks: Iterable[ChunkRecord]) -> bytes:
    chunks = list(chunks)
    header = zlib.compress(json.dumps([_entry(c) for c in chunks], separators=(",", ":")).encode())
    return b"".join([MAGIC, _LENGTH.pack(len(header)), header, *(c.data for c in chunks)])


def decode_chunks(body: bytes) -> list[ChunkRecord]:
    """The chunks of a body as `encode_chunks` wrote it; BundleRefused naming the part that is wrong.

    Only the framing is checked here (each seq once, lengths that add up to the body); the chunks'
    columns are checked where they are staged."""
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
        if inflate.unconsumed_tail or not inflate.eof:
            raise BundleRefused(f"chunks header: over {MAX_HEADER_BYTES} bytes, or cut short")
        entries = json.loads(text, parse_constant=_no_constant)
    except (zlib.error, UnicodeDecodeError, ValueError, RecursionError):
        raise BundleRefused("chunks header: not zlib-compressed JSON") from None
    if not isinstance(entries, list) or not 1 <= len(entries) <= MAX_CHUNKS_PER_BATCH:
        raise BundleRefused(f"chunks header: expected a list of 1 to {MAX_CHUNKS_PER_BATCH} chunks")
    at, chunks, seqs = start + header_length, [], set()
    for i, entry in enumerate(entries):
        seq, length, meta = _checked_entry(entry, f"chunks[{i}]")
        if seq in seqs:
            raise BundleRefused(f"chunks[{i}].seq: {seq} is in this batch twice")
        if at + length > len(body):
            raise BundleRefused(f"chunks[{i}].length: {length} bytes, but the body ends before them")
        seqs.add(seq)
        chunks.append(ChunkRecord(seq, meta, body[at : at + length]))
        at += length
    if at != len(body):
        raise BundleRefused(f"chunks body: {len(body) - at} bytes after the last chunk")
    return chunks


def _checked_entry(entry: Any, where: str) -> tuple[int, int, dict[str, Any]]:
    if not isinstance(entry, dict) or set(entry) != {"seq", "length", "meta"}:
        raise BundleRefused(f"{where}: expected an object of seq, length and meta")
    seq, length, meta = entry["seq"], entry["length"], entry["meta"]
    if not isinstance(seq, int) or isinstance(seq, bool) or not 0 <= seq < MAX_SEQ:
        raise BundleRefused(f"{where}.seq: expected a whole number from 0 to {MAX_SEQ - 1}")
    if not isinstance(length, int) or isinstance(length, bool) or length < 1:
        raise BundleRefused(f"{where}.length: expected a whole number of bytes, at least 1")
    if not isinstance(meta, dict) or not all(isinstance(v, (int, float, str)) or v is None for v in meta.values()):
        raise BundleRefused(f"{where}.meta: expected an object of numbers and text")
    if any(isinstance(v, float) and not math.isfinite(v) for v in meta.values()):
        raise BundleRefused(f"{where}.meta: numbers must be finite")
    return seq, length, meta


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not a JSON number")
