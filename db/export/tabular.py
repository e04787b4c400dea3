"""The record as data: a zip of CSV files (one per table) or one JSON document.

Both are byte-for-byte reproducible: fixed zip entry times and permissions, sorted JSON keys,
floats written by `repr` (the shortest text that reads back as the same number).
"""

from __future__ import annotations

import csv
import io
import json
import zipfile
from typing import Any, BinaryIO

from db.export.collect import TABLE_COLUMNS, ExportData

FORMAT_NAME = "exo-session-export"
FORMAT_VERSION = 2  # 2: sessions.tam_deg became total_passive_motion_deg
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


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


def write_csv_zip(data: ExportData, out: BinaryIO) -> None:
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=6) as archive:
        for name in sorted(data.tables):
            entry = zipfile.ZipInfo(f"{name}.csv", date_time=_ZIP_TIME)
            entry.compress_type = zipfile.ZIP_DEFLATED
            entry.external_attr = 0o644 << 16
            archive.writestr(entry, _csv_bytes(data.tables[name], TABLE_COLUMNS[name]))


def write_json(data: ExportData, out: BinaryIO) -> None:
    document = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "deidentified": data.deidentified,
        "from": data.start.isoformat(),
        "to": data.end.isoformat(),
        "timezone": data.timezone,
        **data.tables,
    }
    text = json.dumps(document, sort_keys=True, indent=1, ensure_ascii=False, allow_nan=False)
    out.write(text.encode("utf-8") + b"\n")
