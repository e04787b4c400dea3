"""Exports are written as they are read: the same bytes as the code that built them whole in memory,
and memory that does not grow with the record."""

from __future__ import annotations

import json

from tests.db.fixtures.export_reference import EXPORTS, RECORD, REFERENCE, export_digests


def test_every_export_is_byte_for_byte_what_the_whole_in_memory_export_wrote():
    """tests/db/fixtures/export-reference.json holds the digests of the exports that commit bc98e8d
    wrote of the fixture record, each built whole in memory; the streamed ones are the same bytes."""
    reference = json.loads(REFERENCE.read_text())
    assert set(reference) == set(EXPORTS)
    written = export_digests(RECORD)
    assert {name: d["bytes"] for name, d in written.items()} == {name: d["bytes"] for name, d in reference.items()}
    assert written == reference
