"""Where exo-session keeps its files: the platform's user data folder, or $EXO_SESSION_DATA_DIR."""

from __future__ import annotations

import os
from pathlib import Path

import platformdirs

DATA_DIR_VARIABLE = "EXO_SESSION_DATA_DIR"


def data_dir() -> Path:
    override = os.environ.get(DATA_DIR_VARIABLE)
    return Path(override) if override else platformdirs.user_data_path("exo-session", appauthor=False)
