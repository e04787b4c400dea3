"""`run --fault` refuses what would not do what it says: a ':' with no channel after it (taken
for both channels), a time after the session's end (never fires, without a word)."""

import pytest

from tests.cli import run_cli


@pytest.mark.parametrize(
    ("fault", "words"),
    [
        ("stuck@5:", ("no channel after ':'", "proximal or distal")),
        ("stuck@5: ", ("no channel after ':'",)),
        ("stuck@99999", ("stuck@99999 is after the end of tendon-glide-standard", "give a time from 0 to")),
        ("dropout@700:distal", ("after the end",)),
    ],
)
def test_a_fault_that_would_not_fire_as_written_is_refused(capsys, fault, words):
    result = run_cli(capsys, "run", "--protocol", "tendon-glide-standard", "--fast", "--fault", fault)
    assert (result.returncode, result.stdout) == (2, ""), result
    assert result.stderr.count("\n") == 1 and "--fault" in result.stderr, result.stderr
    for word in words:
        assert word in result.stderr, result.stderr


def test_a_fault_within_the_session_fires(capsys):
    result = run_cli(capsys, "run", "--protocol", "tendon-glide-standard", "--fast", "--fault", "stuck@5:distal")
    assert result.returncode == 3, result  # tripped: the stuck sensor was seen
