"""Counts and durations in words for the patient's screens ("1 minute", never "1 minutes"), and the
program's own words about a failure set apart, for the therapist the patient calls."""

from __future__ import annotations


def plural(count: int, word: str, words: str | None = None) -> str:
    """`count` and the word for it: plural(1, "stop") is "1 stop", plural(2, "stop") "2 stops"."""
    return f"{count} {word if count == 1 else (words or word + 's')}"


def duration_words(seconds: float) -> str:
    """A session's length as a person says it: "8 seconds", "1 minute 5 seconds", "10 minutes"."""
    minutes, rest = divmod(max(0, round(seconds)), 60)  # 599.99 s of samples is "10 minutes"
    if not minutes:
        return plural(rest, "second")
    return plural(minutes, "minute") + (f" {plural(rest, 'second')}" if rest else "")


def for_the_therapist(said: str, detail: str) -> str:
    """A plain sentence for the patient, then the program's detail for the therapist they will call."""
    return f"{said} (For your therapist: {detail}.)"
