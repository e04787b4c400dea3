"""The sample blob: about one second of 100 Hz samples in a few kilobytes, decoded exactly with numpy.

Codec 1 (docs/record.md, "Sample blob format"): each channel is quantised to int32 with a fixed
scale, NaN becoming the reserved value −2³¹; each channel is delta-encoded along time (wrapping
int32 arithmetic, so the decoder's cumulative sum is the exact inverse), zigzag-mapped so small
steps of either sign are small unsigned numbers, split into four byte planes (all low bytes,
then all second bytes, ...), and the whole compressed with zlib. The chunk row stores the
channel names, the sample count and the first sample's time; times in the blob are offsets
from it.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping, Sequence

import numpy as np

from protocols.records import CHANNELS, JOINTS, Sample

CODEC = 1
#: The value that stands for NaN (a missing sensor reading) after quantisation.
NAN_SENTINEL = np.iinfo(np.int32).min
_LARGEST = np.iinfo(np.int32).max

#: Channel name → quantisation step, in codec 1's fixed order. `true_deg.*` only where known.
SCALES: dict[str, float] = {
    "t_s": 1e-5,  # 10 µs, offset from the chunk's first sample
    **{f"target_deg.{j}": 0.01 for j in JOINTS},
    **{f"measured_deg.{j}": 0.01 for j in JOINTS},
    **{f"effort.{c}": 1e-4 for c in CHANNELS},
    **{f"piston_m.{c}": 1e-6 for c in CHANNELS},
    **{f"pressure_pa.{c}": 10.0 for c in CHANNELS},
    "segment": 1.0,
    **{f"true_deg.{j}": 0.01 for j in JOINTS},
}
REQUIRED = [name for name in SCALES if not name.startswith("true_deg.")]
TRUE_CHANNELS = [f"true_deg.{j}" for j in JOINTS]

Columns = dict[str, np.ndarray]


def columns_from_samples(samples: Sequence[Sample]) -> Columns:
    """Samples as one float64 array per channel; `true_deg` only when every sample has it."""
    columns: Columns = {"t_s": np.array([s.t_s for s in samples], dtype=np.float64)}
    for field, names in (
        ("target_deg", JOINTS),
        ("measured_deg", JOINTS),
        ("effort", CHANNELS),
        ("piston_m", CHANNELS),
        ("pressure_pa", CHANNELS),
    ):
        block = np.array([getattr(s, field) for s in samples], dtype=np.float64).reshape(len(samples), len(names))
        for i, name in enumerate(names):
            columns[f"{field}.{name}"] = block[:, i]
    columns["segment"] = np.array([s.segment for s in samples], dtype=np.float64)
    if samples and any(s.true_deg is not None for s in samples):
        nan3 = (np.nan, np.nan, np.nan)
        block = np.array([s.true_deg if s.true_deg is not None else nan3 for s in samples], dtype=np.float64)
        for i, joint in enumerate(JOINTS):
            columns[f"true_deg.{joint}"] = block[:, i]
    return columns


def samples_from_columns(columns: Mapping[str, np.ndarray]) -> list[Sample]:
    """The inverse of `columns_from_samples` (to the quantisation, after a round trip)."""
    has_true = "true_deg.mcp" in columns

    def triple(field: str, k: int):
        return tuple(float(columns[f"{field}.{j}"][k]) for j in JOINTS)

    def pair(field: str, k: int):
        return tuple(float(columns[f"{field}.{c}"][k]) for c in CHANNELS)

    return [
        Sample(
            t_s=float(columns["t_s"][k]),
            target_deg=triple("target_deg", k),
            measured_deg=triple("measured_deg", k),
            effort=pair("effort", k),
            piston_m=pair("piston_m", k),
            pressure_pa=pair("pressure_pa", k),
            segment=int(columns["segment"][k]),
            true_deg=triple("true_deg", k) if has_true else None,
        )
        for k in range(len(columns["t_s"]))
    ]


def channel_names(columns: Mapping[str, np.ndarray]) -> list[str]:
    missing = [name for name in REQUIRED if name not in columns]
    if missing:
        raise ValueError(f"sample columns lack {', '.join(missing)}")
    return [name for name in SCALES if name in columns]


def quantise(values: np.ndarray, scale: float | np.ndarray) -> np.ndarray:
    """Round to the nearest step; NaN → the sentinel; beyond int32 (or ±inf) saturates."""
    scaled = np.asarray(values, dtype=np.float64) / scale
    missing = np.isnan(scaled)
    q = np.rint(np.clip(np.where(missing, 0.0, scaled), -_LARGEST, _LARGEST)).astype(np.int32)
    q[missing] = NAN_SENTINEL
    return q


def encode_chunk(columns: Mapping[str, np.ndarray]) -> tuple[bytes, str]:
    """Encode a chunk; returns the blob and its channel list (comma-separated) for the chunk row."""
    names = channel_names(columns)
    t = np.asarray(columns["t_s"], dtype=np.float64)
    if t.size == 0:
        raise ValueError("a chunk needs at least one sample")
    offsets = {"t_s": t - t[0]}
    values = np.stack([np.asarray(offsets.get(name, columns[name]), dtype=np.float64) for name in names])
    q = quantise(values, np.array([[SCALES[name]] for name in names]))
    delta = q.copy()
    delta[:, 1:] = q[:, 1:] - q[:, :-1]  # wraps modulo 2**32, as the decoder's cumsum does
    zigzag = ((delta << 1) ^ (delta >> 31)).astype("<u4")
    planes = zigzag.view(np.uint8).reshape(len(names), t.size, 4).transpose(2, 0, 1)
    return zlib.compress(np.ascontiguousarray(planes).tobytes(), 6), ",".join(names)


class BadChunk(ValueError):
    """A blob that is not codec 1 for its channels and sample count (one line: what is wrong)."""


def _inflated(data: bytes, size: int) -> bytes:
    """The blob decompressed, which must be exactly `size` bytes: never more is inflated (a small
    blob that would inflate to gigabytes is refused after `size` + 1 bytes)."""
    inflater = zlib.decompressobj()
    try:
        raw = inflater.decompress(data, size + 1)
        if len(raw) > size or inflater.unconsumed_tail:
            raise BadChunk(f"its data holds more than the {size} bytes its channels and sample count make")
        if not inflater.eof:
            raise BadChunk("its data ends early (not a whole zlib stream)")
    except zlib.error as error:
        raise BadChunk(f"its data is not a zlib stream ({error})") from None
    if inflater.unused_data:
        raise BadChunk("its data goes on past its zlib stream")
    if len(raw) != size:
        raise BadChunk(f"its data holds {len(raw)} bytes, not the {size} its channels and sample count make")
    return raw


def _quantised(data: bytes, names: list[str], sample_count: int, channels: int | None = None) -> np.ndarray:
    """The blob's int32 steps, channels × samples (NaN still the sentinel), of its first `channels`
    only when given (the whole blob inflated and its size checked either way); BadChunk if it is
    not that."""
    raw = _inflated(data, 4 * len(names) * sample_count)
    planes = np.frombuffer(raw, dtype=np.uint8).reshape(4, len(names), sample_count)[:, :channels]
    zigzag = np.ascontiguousarray(planes.transpose(1, 2, 0)).view("<u4").reshape(planes.shape[1], sample_count)
    delta = ((zigzag >> 1) ^ (-(zigzag & 1)).astype(np.uint32)).view(np.int32)
    return np.cumsum(delta, axis=1, dtype=np.int32)


def chunk_time_offsets(data: bytes, channels: str, sample_count: int) -> np.ndarray:
    """The samples' times in the blob, seconds after the chunk's first (the first is 0): decoded as
    `decode_chunk` decodes them, so a blob this reads, every export reads. BadChunk if it cannot be."""
    names = channels.split(",")
    if names != [name for name in SCALES if name in names] or not set(REQUIRED) <= set(names):
        raise BadChunk(f"channels {channels[:80]!r}: not codec {CODEC}'s channels")
    return _quantised(data, names, sample_count, channels=1)[0] * SCALES["t_s"]  # t_s comes first


def decode_chunk(data: bytes, channels: str, sample_count: int, t_start_s: float) -> Columns:
    """Decode a chunk blob back to float64 arrays (NaN where the sentinel was)."""
    names = channels.split(",")
    q = _quantised(data, names, sample_count)
    values = np.where(q == NAN_SENTINEL, np.nan, q.astype(np.float64) * np.array([[SCALES[n]] for n in names]))
    columns = dict(zip(names, values, strict=True))
    columns["t_s"] = columns["t_s"] + t_start_s
    return columns


#: Decimals of the exports' sample values (db.export).
EXPORT_DECIMALS = 6


def decode_rounded(data: bytes, channels: str, sample_count: int, t_start_s: float) -> dict[str, list[float | None]]:
    """Decode a chunk to Python floats, each what round(value, EXPORT_DECIMALS) gives of its
    decode_chunk value, None where that is NaN; about ten times faster than rounding each.

    A channel whose step is 10⁻ᵏ (k ≤ EXPORT_DECIMALS) decodes to q·step, within a few ulps of the
    decimal q·10⁻ᵏ and so far nearer it than to any other multiple of 10⁻⁶: rounded, it is the
    double nearest q·10⁻ᵏ, which is what the correctly rounded division q / 10ᵏ gives. A whole step
    decodes to a whole number, which rounding keeps. `t_s`, offset by the chunk's start, is
    rounded value by value."""
    names = channels.split(",")
    q = _quantised(data, names, sample_count)
    columns: dict[str, list[float | None]] = {}
    for name, steps in zip(names, q, strict=True):
        step = SCALES[name]
        if step.is_integer():
            values = (steps * step).tolist()
        elif step in _POWERS_OF_TEN and name != "t_s":
            values = (steps / _POWERS_OF_TEN[step]).tolist()
        else:
            offset = t_start_s if name == "t_s" else 0.0
            values = [round(v, EXPORT_DECIMALS) for v in (steps * step + offset).tolist()]
        missing = steps == NAN_SENTINEL
        columns[name] = (
            [None if gap else v for v, gap in zip(values, missing.tolist(), strict=True)] if missing.any() else values
        )
    return columns


#: The steps of SCALES that are 10⁻ᵏ (k ≤ EXPORT_DECIMALS), each with its 10ᵏ.
_POWERS_OF_TEN = {
    step: float(10**k) for k in range(1, EXPORT_DECIMALS + 1) for step in SCALES.values() if step == float(f"1e-{k}")
}


def concatenate(chunks: Sequence[Columns]) -> Columns:
    """Chunks of one session joined in order (channels present in every chunk)."""
    if not chunks:
        return {name: np.empty(0) for name in REQUIRED}
    names = [n for n in chunks[0] if all(n in c for c in chunks)]
    return {name: np.concatenate([c[name] for c in chunks]) for name in names}
