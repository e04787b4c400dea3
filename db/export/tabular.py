"""The record as data: a zip of CSV files (one per table) or one JSON document.

Both are byte-for-byte reproducible: fixed zip entry times and permissions, sorted JSON keys,
floats written by `repr` (the shortest text that reads back as the same number). Both are
written as the record is read: the step results and the samples a piece at a time (a chunk of
samples, a few hundred step results), never the whole table, in the same bytes as when the
export was built whole in memory (one exception, write_csv_zip's).
"""

from __future__ import annotations

import csv
import io
import json
import zipfile
from collections.abc import Iterable, Iterator
from functools import lru_cache
from itertools import islice, repeat
from typing import Any, BinaryIO

from db.export.collect import SAMPLE_COLUMNS, TABLE_COLUMNS, ExportData, SampleRows, StepRows
from db.export.json_text import StreamedArray, items, write_document

FORMAT_NAME = "exo-session-export"
FORMAT_VERSION = 2  # 2: sessions.tam_deg became total_passive_motion_deg
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)
#: Rows of a streamed table written at a time.
_ROWS_A_PIECE = 500
#: The most characters `repr` gives a float ("-2.2250738585072014e-308") and the record's 64-bit ints.
_FLOAT_CHARS, _INT_CHARS = 24, 20


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (dict, list)):
        return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return str(value)


def _csv_bytes(rows: list[dict[str, Any]], columns: list[str]) -> bytes:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in columns])
    return buffer.getvalue().encode("utf-8")


def _csv_text(rows: Iterable[Iterable[str]]) -> str:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(rows)
    return buffer.getvalue()


def _texts(values: list[Any], none: str) -> list[str]:
    """Each value as `repr` writes it (a float the shortest text that reads back the same; an int), None as `none`."""
    texts = list(map(repr, values))
    if None in values:
        texts = [none if v is None else text for v, text in zip(values, texts, strict=True)]
    return texts


def _step_csv(steps: StepRows) -> Iterator[str]:
    columns = TABLE_COLUMNS["step_results"]
    yield _csv_text([columns])
    rows = iter(steps)
    while piece := list(islice(rows, _ROWS_A_PIECE)):
        yield _csv_text([_cell(row.get(c)) for c in columns] for row in piece)


def _step_csv_bound(steps: StepRows) -> int:
    """At most this many bytes: ints and floats as long as they can be, the pose its longest, every
    character four bytes, every one a quote that CSV doubles."""
    count, longest_pose = steps.size()
    columns = TABLE_COLUMNS["step_results"]
    widest = 3 * _INT_CHARS + (8 * longest_pose + 2) + len("false") + (len(columns) - 5) * _FLOAT_CHARS
    return len(_csv_text([columns])) + count * (widest + len(columns))


def _sample_csv(samples: SampleRows) -> Iterator[str]:
    """The samples' lines, a chunk at a time: joined with commas as csv.writer would, none of the
    numbers (or the empty cell of a dropout, among 18) being a cell it quotes."""
    yield _csv_text([SAMPLE_COLUMNS])
    for block in samples:
        cells = [
            _texts(block.columns[c], "") if c in block.columns else repeat("", block.count) for c in SAMPLE_COLUMNS[1:]
        ]
        lines = map(",".join, zip(repeat(str(block.session_id), block.count), *cells, strict=True))
        yield "\n".join(lines) + "\n" if block.count else ""


def _sample_csv_bound(samples: SampleRows) -> int:
    widest = _INT_CHARS + (len(SAMPLE_COLUMNS) - 1) * _FLOAT_CHARS + len(SAMPLE_COLUMNS)
    return len(_csv_text([SAMPLE_COLUMNS])) + samples.count() * widest


def _write_streamed(archive: zipfile.ZipFile, entry: zipfile.ZipInfo, pieces: Iterable[str], most_bytes: int) -> None:
    """An entry written a piece at a time. ZipFile.writestr, given the whole, puts the ZIP64 extra
    field in the entry's local header when its size needs it; written as it is read, the size is
    not known until the end, so the field is there when an upper bound of it (`most_bytes`) needs
    it: the same bytes, unless an entry under 2 GiB has a bound over it (samples: more than about
    4.3 million, some 6 GB of memory when the export was built whole)."""
    with archive.open(entry, "w", force_zip64=most_bytes * 1.05 > zipfile.ZIP64_LIMIT) as member:
        for piece in pieces:
            member.write(piece.encode("utf-8"))


def write_csv_zip(data: ExportData, out: BinaryIO) -> None:
    """One entry per table, in name order; the step results and the samples written as they are read."""
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=6) as archive:
        for name in sorted(TABLE_COLUMNS):
            entry = zipfile.ZipInfo(f"{name}.csv", date_time=_ZIP_TIME)
            entry.compress_type = zipfile.ZIP_DEFLATED
            entry.external_attr = 0o644 << 16
            if name == "samples":
                _write_streamed(archive, entry, _sample_csv(data.samples), _sample_csv_bound(data.samples))
            elif name == "step_results":
                _write_streamed(archive, entry, _step_csv(data.step_results), _step_csv_bound(data.step_results))
            else:
                archive.writestr(entry, _csv_bytes(data.tables[name], TABLE_COLUMNS[name]))


@lru_cache(maxsize=8)
def _sample_item(names: tuple[str, ...]) -> str:
    """A sample as an item of the samples array, its values (keys in sorted order) left to str.format."""
    keys = (json.dumps(name, ensure_ascii=False).replace("{", "{{").replace("}", "}}") for name in names)
    return "  {{\n" + ",\n".join(f"   {key}: {{}}" for key in keys) + "\n  }}"


def _sample_json(samples: SampleRows) -> Iterator[str]:
    """Each chunk's samples as items of the samples array, as json.dumps writes them."""
    for block in samples:
        names = tuple(sorted(["session_id", *block.columns]))
        texts = [
            repeat(str(block.session_id), block.count) if name == "session_id" else _texts(block.columns[name], "null")
            for name in names
        ]
        yield ",\n".join(map(_sample_item(names).format, *texts))


def write_json(data: ExportData, out: BinaryIO) -> None:
    """The document written member by member, the step results and the samples item by item."""
    document = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "deidentified": data.deidentified,
        "from": data.start.isoformat(),
        "to": data.end.isoformat(),
        "timezone": data.timezone,
        **data.tables,
        "step_results": StreamedArray(items(data.step_results)),
        "samples": StreamedArray(_sample_json(data.samples)),
    }
    write_document(out, document)
