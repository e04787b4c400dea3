"""The calibration file is an ordinary file of the user's: the usual permissions, kept when replaced."""

import os
import stat

from exo_driver.real_rig.calibration import CalibrationStore
from tests.emulated_rigs import true_calibration


def test_a_new_calibration_file_gets_the_umask_permissions_and_a_replaced_one_keeps_its_own(tmp_path):
    store = CalibrationStore(tmp_path)
    calibration = true_calibration()
    previous = os.umask(0o022)
    try:
        path = store.save(calibration)
        assert stat.S_IMODE(path.stat().st_mode) == 0o644
        path.chmod(0o600)
        store.save(calibration)
    finally:
        os.umask(previous)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert store.load(calibration.device_id) == calibration
    assert [p.name for p in path.parent.iterdir()] == [path.name]
