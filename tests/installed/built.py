"""The product as a clinic installs it: the sdist built from this checkout, the wheel built from that
sdist (as pip and pipx build one from a source release), and the files each carries.

Built from the sdist, not the folder, so a file the sdist leaves out is missing from the wheel too.
The sdist is built from a copy of the checkout's files (those git keeps or would keep), never in
the checkout: its exo_session.egg-info (left by the editable install) lists the files of an
earlier build, and setuptools would ship those whatever pyproject.toml says now. Two builds at once
never share a folder.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
#: The import packages the distribution ships (pyproject.toml's [tool.setuptools.packages.find]).
PACKAGES = ("app", "exo_driver", "protocols", "db")
BUILD_TIMEOUT_S = 300


def checkout_files(*under: str) -> set[str]:
    """The files of this checkout that git keeps or would keep (tracked, or new and not ignored),
    relative to it; only those `under` these folders when given."""
    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z", "--", *under],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return {path for path in listed.split("\0") if path and (ROOT / path).is_file()}


def source_files() -> set[str]:
    """Every file under the packages: what the installed product must hold."""
    return checkout_files(*PACKAGES)


def build_sdist(folder: Path) -> Path:
    """The sdist of a clean copy of this checkout, by setuptools' own build backend (no network,
    no isolation)."""
    copy = folder / "checkout"
    for path in checkout_files():
        (copy / path).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / path, copy / path)
    code = "import sys; from setuptools import build_meta; print(build_meta.build_sdist(sys.argv[1]))"
    done = subprocess.run(
        [sys.executable, "-c", code, str(folder / "sdist")],
        cwd=copy,
        capture_output=True,
        text=True,
        timeout=BUILD_TIMEOUT_S,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return folder / "sdist" / done.stdout.strip().splitlines()[-1]


def build_wheel(folder: Path) -> Path:
    """The wheel built from the sdist of this checkout, in `folder`."""
    sdist = build_sdist(folder)
    with tarfile.open(sdist) as archive:
        archive.extractall(folder / "source", filter="data")
    (source,) = (folder / "source").iterdir()
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--quiet",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            str(folder / "dist"),
            ".",
        ],
        cwd=source,
        capture_output=True,
        text=True,
        timeout=BUILD_TIMEOUT_S,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    (wheel,) = (folder / "dist").glob("*.whl")
    return wheel


def sdist_files(sdist: Path) -> set[str]:
    """The sdist's files under the packages, relative to its top folder."""
    with tarfile.open(sdist) as archive:
        names = [member.name.split("/", 1)[1] for member in archive.getmembers() if member.isfile()]
    return {name for name in names if name.split("/", 1)[0] in PACKAGES}


def wheel_files(wheel: Path) -> set[str]:
    """The wheel's files under the packages (its .dist-info left aside)."""
    with zipfile.ZipFile(wheel) as archive:
        return {name for name in archive.namelist() if name.split("/", 1)[0] in PACKAGES and not name.endswith("/")}
