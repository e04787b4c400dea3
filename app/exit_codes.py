"""Exit codes of `exo-session`, one place for all of them (docs/architecture.md, The command line)."""

OK = 0
RUNTIME_FAILURE = 1
BAD_INPUT = 2
SAFETY_TRIP = 3
