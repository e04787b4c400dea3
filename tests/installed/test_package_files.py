"""The sdist and the wheel carry every file of the packages: the code and each file it reads beside
itself at run time (the apps' stylesheets, the built-in protocols, Alembic's template), so the next
one added cannot be left out of pyproject.toml's package data unnoticed (an installed app that
cannot find its stylesheet does not start)."""

from __future__ import annotations

import pytest

from tests.installed.built import build_wheel, sdist_files, source_files, wheel_files


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    folder = tmp_path_factory.mktemp("built")
    wheel = build_wheel(folder)
    (sdist,) = (folder / "sdist").glob("*.tar.gz")
    return sdist, wheel


def test_the_repository_has_runtime_files_beside_the_code():
    """What the comparisons below stand on: the checkout's packages hold files other than Python."""
    resources = {path for path in source_files() if not path.endswith(".py")}
    assert {"app/tui/components/patient.tcss", "app/tui/components/therapist.tcss"} <= resources


def test_the_sdist_carries_every_file_of_the_packages(built):
    sdist, _ = built
    missing = sorted(source_files() - sdist_files(sdist))
    assert missing == [], f"missing from the sdist: {missing}; add them to pyproject.toml's package data"


def test_the_wheel_built_from_the_sdist_holds_exactly_the_files_of_the_packages(built):
    _, wheel = built
    in_wheel, in_source = wheel_files(wheel), source_files()
    missing, extra = sorted(in_source - in_wheel), sorted(in_wheel - in_source)
    assert missing == [], f"missing from the wheel: {missing}; add them to pyproject.toml's package data"
    assert extra == [], f"in the wheel but not in the repository: {extra}"
