"""Short protocol files for the sessions the e2e tests run in real time.

One repetition of the given poses, no warm-up and no rest, at the product's speed cap: the
moves take most of the session, so the holds set its length and a test gives them short.
"""

from __future__ import annotations

from pathlib import Path

from protocols import protocol_to_toml, resolve_protocol, validate_protocol


def short_protocol_file(path: Path, holds_s: dict[str, float]) -> Path:
    """A protocol that moves to each pose of `holds_s` in order and holds it that many seconds."""
    data = resolve_protocol("tendon-glide-standard").model_dump(mode="json")
    data.update(
        repetitions=1,
        warmup_cycles=0,
        rest_s=0,
        steps=[{"pose": pose, "hold_s": hold_s} for pose, hold_s in holds_s.items()],
    )
    path.write_text(protocol_to_toml(validate_protocol(data, "test")))
    return path
