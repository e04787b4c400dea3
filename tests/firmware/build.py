"""Builds the firmware core's host-side programs with gcc."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

FIRMWARE = Path(__file__).resolve().parents[2] / "firmware"
CORE_SOURCES = sorted((FIRMWARE / "core").glob("*.c"))
WARNINGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-Wshadow", "-Wpedantic"]
SANITIZERS = ["-g", "-O1", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"]


class FirmwareBuild:
    def __init__(self, folder: Path) -> None:
        gcc = shutil.which("gcc")
        if gcc is None:
            pytest.fail("gcc is needed to build and test the firmware core on the host (apt-get install gcc)")
        self.gcc, self.folder, self._built = gcc, folder, {}

    def program(self, name: str, sanitized: bool = True) -> Path:
        """firmware/tests/<name>.c linked with the core; sanitized with ASan and UBSan."""
        key = (name, sanitized)
        if key not in self._built:
            out = self.folder / (name + ("-sanitized" if sanitized else ""))
            flags = WARNINGS + (SANITIZERS if sanitized else ["-O2"])
            sources = [str(s) for s in CORE_SOURCES] + [str(FIRMWARE / "tests" / f"{name}.c")]
            result = subprocess.run([self.gcc, *flags, *sources, "-o", str(out)], capture_output=True, text=True)
            assert result.returncode == 0, f"gcc failed on {name}:\n{result.stderr}"
            self._built[key] = out
        return self._built[key]
