"""The sample blob decodes to what was recorded, to the quantisation, NaN included."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from db.samples import (
    SCALES,
    chunk_time_offsets,
    columns_from_samples,
    decode_chunk,
    decode_rounded,
    encode_chunk,
    samples_from_columns,
)
from protocols.records import Sample

finite = lambda bound: st.floats(min_value=-bound, max_value=bound, allow_nan=False)  # noqa: E731
maybe_missing = lambda bound: st.one_of(finite(bound), st.just(math.nan))  # noqa: E731


#: Samples in a drawn chunk: the encoding is column by column (steps, their deltas, zlib) with nothing
#: that depends on a chunk's length, so 30 samples (29 deltas a channel) reach what 120 did, at a
#: quarter of the draws (drawing the values is most of this test's time).
CHUNK_SAMPLES = 30


@st.composite
def chunks(draw):
    n = draw(st.integers(1, CHUNK_SAMPLES))
    t0 = draw(st.floats(0, 3600, allow_nan=False))
    with_true = draw(st.booleans())
    samples = []
    for k in range(n):
        triple = lambda bound: tuple(draw(maybe_missing(bound)) for _ in range(3))  # noqa: E731
        samples.append(
            Sample(
                t_s=t0 + 0.01 * k + draw(st.floats(0, 0.004)),
                target_deg=tuple(draw(finite(180)) for _ in range(3)),
                measured_deg=triple(180),
                effort=(draw(finite(1)), draw(finite(1))),
                piston_m=(draw(finite(0.1)), draw(finite(0.1))),
                pressure_pa=(draw(finite(1e6)), draw(finite(1e6))),
                segment=draw(st.integers(0, 10_000)),
                true_deg=triple(180) if with_true else None,
            )
        )
    return samples


def _close(original: Sample, decoded: Sample) -> None:
    pairs = [("t_s", [original.t_s], [decoded.t_s])]
    for field in ("target_deg", "measured_deg", "effort", "piston_m", "pressure_pa", "true_deg"):
        a, b = getattr(original, field), getattr(decoded, field)
        assert (a is None) == (b is None), field
        if a is not None:
            pairs.append((field, a, b))
    assert decoded.segment == original.segment
    for field, values, back in pairs:
        step = SCALES["t_s" if field == "t_s" else f"{field}.{'mcp' if field.endswith('deg') else 'proximal'}"]
        for x, y in zip(values, back, strict=True):
            if math.isnan(x):
                assert math.isnan(y), field
            else:
                assert abs(x - y) <= step / 2 + 1e-9 * max(1.0, abs(x)), (field, x, y)


@settings(max_examples=60, deadline=None)  # each example is up to CHUNK_SAMPLES samples of 20 values
@given(chunks())
def test_a_chunk_round_trips_to_the_quantisation_with_nan_kept(samples):
    columns = columns_from_samples(samples)
    data, channels = encode_chunk(columns)
    decoded = samples_from_columns(decode_chunk(data, channels, len(samples), samples[0].t_s))
    assert len(decoded) == len(samples)
    for original, back in zip(samples, decoded, strict=True):
        _close(original, back)


@settings(max_examples=30, deadline=None)
@given(chunks())
def test_the_clinics_time_check_reads_the_times_every_export_reads(samples):
    """chunk_time_offsets decodes the time channel alone (the clinic's check of every chunk)."""
    data, channels = encode_chunk(columns_from_samples(samples))
    offsets = chunk_time_offsets(data, channels, len(samples))
    assert np.array_equal(offsets, decode_chunk(data, channels, len(samples), 0.0)["t_s"])


def test_a_second_of_smooth_motion_is_small():
    t = np.arange(100) * 0.01
    angle = 45 - 45 * np.cos(np.pi * t)
    samples = [
        Sample(float(tk), (a, a, a), (a, a, a), (0.3, 0.3), (0.01, 0.01), (5e4, 5e4), 0)
        for tk, a in zip(t, angle, strict=True)
    ]
    data, _ = encode_chunk(columns_from_samples(samples))
    raw = 100 * 14 * 8
    assert len(data) < raw / 20


def test_values_beyond_the_integer_range_saturate_instead_of_wrapping():
    sample = Sample(0.0, (1e12, -1e12, 0.0), (math.inf, -math.inf, math.nan), (0, 0), (0, 0), (0, 0), 0)
    columns = columns_from_samples([sample])
    data, channels = encode_chunk(columns)
    back = decode_chunk(data, channels, 1, 0.0)
    assert back["target_deg.mcp"][0] > 2e7 and back["target_deg.pip"][0] < -2e7
    assert back["measured_deg.mcp"][0] > 2e7 and back["measured_deg.pip"][0] < -2e7
    assert math.isnan(back["measured_deg.dip"][0])


#: Steps of int32 at its ends and about zero: where a decoded value is largest, smallest, or flips sign.
EDGE_STEPS = [-(2**31) + 1, -(2**31) + 2, -1, 0, 1, 2**31 - 2, 2**31 - 1]


@st.composite
def quantised_chunks(draw):
    """Any chunk a blob can hold: every channel's steps anywhere in int32 (its ends too), NaN anywhere
    but in t_s, the first sample's time anything a session could have."""
    n = draw(st.integers(1, CHUNK_SAMPLES))  # a value's rounding is its own; its neighbours are its delta
    steps = st.one_of(st.integers(-(2**31) + 1, 2**31 - 1), st.sampled_from(EDGE_STEPS))
    columns = {}
    for name, step in SCALES.items():
        values = draw(arrays(np.int32, n, elements=steps)).astype(np.float64) * step
        if name != "t_s":
            values[draw(arrays(np.bool_, n))] = np.nan
        columns[name] = values
    columns["t_s"] = columns["t_s"] - columns["t_s"][0]
    return columns, draw(st.floats(0, 1e7, allow_nan=False))


@settings(max_examples=100, deadline=None)
@given(quantised_chunks())
def test_the_exports_rounded_decoding_is_each_decoded_value_rounded_to_6_decimals(chunk):
    """What the exports write of a sample (db.samples.decode_rounded) is, bit for bit, round(value, 6)
    of every decoded value, None for NaN: what they wrote when they rounded each value."""
    columns, t_start = chunk
    data, channels = encode_chunk(columns)
    n = len(columns["t_s"])
    decoded = decode_chunk(data, channels, n, t_start)
    expected = {name: [None if math.isnan(v) else round(v, 6) for v in decoded[name].tolist()] for name in decoded}
    rounded = decode_rounded(data, channels, n, t_start)
    assert rounded.keys() == expected.keys()
    for name, values in expected.items():
        assert [None if v is None else v.hex() for v in rounded[name]] == [
            None if v is None else v.hex() for v in values
        ], name
