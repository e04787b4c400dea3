"""The firmware's host-side programs, built with gcc once per test session."""

import pytest

from tests.firmware.build import FirmwareBuild


@pytest.fixture(scope="session")
def firmware_build(tmp_path_factory) -> FirmwareBuild:
    return FirmwareBuild(tmp_path_factory.mktemp("firmware"))
