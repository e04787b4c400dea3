"""How the exoskeleton's two FAMs map onto the finger's three joints.

The proximal FAM pulls a tendon over the MCP joint; the distal FAM pulls one over the PIP and
DIP joints. A tendon's excursion is the sum of moment arm × joint angle over the joints it
crosses, and the FAM shortens by exactly that excursion, so each channel's FAM strain is a
linear function of the joint angles. The controllers work in FAM strain (the report's PI gains
are tuned in strain); poses and limits are in degrees; this module converts between them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from exo_driver.model.fam import DYNAMIC_CORRECTION, DynamicallyCorrected, FixedEndFAM, VolumeStrainModel
from protocols.finger_path import MOMENT_ARMS_M, predicted_path_deg
from protocols.records import Pair, Triple

#: Section 5.1: the constant-force spring that returns the finger to extension (N).
RESTORING_FORCE_N = 4.58
#: Which joints each channel's tendon crosses, by index into JOINTS.
CHANNEL_JOINTS: tuple[tuple[int, ...], tuple[int, ...]] = ((0,), (1, 2))


@dataclass(frozen=True)
class FingerGeometry:
    """The device's tendon routing. Moment arms in metres at MCP, PIP, DIP."""

    moment_arm_m: Triple = MOMENT_ARMS_M
    fam_length_m: float = 0.054

    def channel_strain(self, joint_deg: Triple) -> Pair:
        """FAM strain per channel that holds the finger at `joint_deg` (NaN propagates)."""
        r, l0 = self.moment_arm_m, self.fam_length_m
        k = math.pi / 180.0
        return (
            r[0] * joint_deg[0] * k / l0,
            (r[1] * joint_deg[1] + r[2] * joint_deg[2]) * k / l0,
        )

    def excursion_m(self, joint_deg: Triple) -> Pair:
        """Tendon excursion per channel (m) at `joint_deg`."""
        r = self.moment_arm_m
        k = math.pi / 180.0
        return (r[0] * joint_deg[0] * k, (r[1] * joint_deg[1] + r[2] * joint_deg[2]) * k)

    @staticmethod
    def predicted_joint_deg(targets_deg: np.ndarray) -> np.ndarray:
        """Where a nominal finger's joints end up for targets (N, 3): on its path
        (protocols/finger_path.py), the PIP almost to its end range before the DIP moves.

        Used to refuse plans that would carry a joint past its limit: a partial hook fist
        (PIP 60°, DIP 40°) asks for an excursion this finger makes as PIP ≈ 82°, DIP 0°.
        """
        return predicted_path_deg(targets_deg)

    def equivalent_deg(self, joint_deg: Triple) -> Pair:
        """Each channel's excursion as the angle of its first joint alone (MCP, PIP), degrees.

        The unit in which a channel's overshoot, speed and tracking error are judged: the
        distal channel moves PIP and DIP together, in proportions the patient's finger decides.
        """
        r = self.moment_arm_m
        return (joint_deg[0], joint_deg[1] + r[2] / r[1] * joint_deg[2])


class DeviceModel:
    """What the host knows of the device: tendon routing, FAM model, syringe size.

    Nominal values, never the simulated plant's own: the supervisor's model-residual check
    compares the excursion the plunger's volume predicts with the one the flex sensors report.
    The volume → excursion relation is tabulated once (4001 points; interpolation error below
    1e-7 strain), because the check runs every tick.
    """

    def __init__(
        self,
        geometry: FingerGeometry | None = None,
        fam: VolumeStrainModel | None = None,
        syringe_area_m2: float = math.pi * 0.013**2,
    ) -> None:
        self.geometry = geometry or FingerGeometry()
        self.fam = fam or DynamicallyCorrected(FixedEndFAM(), DYNAMIC_CORRECTION)
        self.syringe_area_m2 = syringe_area_m2
        self._max_piston_m = self.fam.max_volume_change / syringe_area_m2
        strains = self.fam.strain_from_volume(np.linspace(0.0, self.fam.max_volume_change, 4001))
        self._excursion_table = [float(e) for e in strains * self.geometry.fam_length_m]

    def excursion_from_piston_m(self, piston_m: float) -> float:
        """Tendon excursion (m) the FAM makes when the plunger has moved `piston_m`."""
        table = self._excursion_table
        if piston_m <= 0.0:
            return 0.0
        if piston_m >= self._max_piston_m:
            return table[-1]
        position = piston_m / self._max_piston_m * (len(table) - 1)
        i = int(position)
        w = position - i
        return table[i] + w * (table[i + 1] - table[i]) if w else table[i]
