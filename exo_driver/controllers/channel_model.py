"""The nominal pump + FAM model of one channel, inverted: the duty a strain rate needs.

The report's key result (section 3.5) is that a FAM's strain follows the fluid volume
whatever the load. So a desired strain rate fixes the plunger speed (dV/dt = dV/dε · dε/dt),
the plunger speed fixes the motor speed (the lead screw), and the motor's steady state gives
the voltage for that speed against the torque of the syringe pressure. Only NOMINAL
parameters go in: a controller never sees the plant it runs on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from exo_driver.model.fam import ELASTIC_PRESSURE_PA_PER_STRAIN, DynamicallyCorrected, FixedEndFAM, VolumeStrainModel
from exo_driver.model.pump import PumpParameters

#: Table points over the stroke: linear interpolation errs by under 0.01 % on the duty per rate
#: and 1 % on the holding duty (at the end of the stroke, where a hanging load's grows fastest).
TABLE_POINTS = 256
#: The tables stop short of the maximum contraction, where dV/dε → 0 and the load pressure
#: grows without bound.
TABLE_END_FRACTION = 0.98


@dataclass(frozen=True)
class ChannelModel:
    """What a model-based controller knows about its channel, all nominal.

    For the linear test bed the defaults are the report's: the fixed-end FAM with the 1.35
    dynamic correction, A.3's pump, the bladder's 230 kPa per unit strain and no hanging load.
    A finger channel passes its own FAM model, pump and the load it expects (the finger's
    4.58 N restoring spring as `load_n`, its joint's stiffness in `elastic_pressure_pa_per_strain`).
    """

    fam: VolumeStrainModel = field(default_factory=lambda: DynamicallyCorrected(FixedEndFAM()))
    pump: PumpParameters = PumpParameters()
    elastic_pressure_pa_per_strain: float = ELASTIC_PRESSURE_PA_PER_STRAIN
    load_n: float = 0.0
    #: Duty the rig adds in the direction of u to break dry friction (the report's 0.53, A.1),
    #: 0 for a rig without it. It spends itself on friction, so u keeps 1 − boost of authority.
    boost_duty: float = 0.0

    def __post_init__(self) -> None:
        if not 0 <= self.boost_duty < 1:
            raise ValueError(f"boost duty must be in [0, 1), got {self.boost_duty}")
        if not self.elastic_pressure_pa_per_strain >= 0:
            raise ValueError(
                f"elastic pressure must be >= 0 Pa per unit strain, got {self.elastic_pressure_pa_per_strain}"
            )
        if not self.load_n >= 0:
            raise ValueError(f"nominal load must be >= 0 N, got {self.load_n}")

    @property
    def max_strain(self) -> float:
        """The end of the tables: just short of the FAM's maximum contraction."""
        return TABLE_END_FRACTION * self.fam.max_strain

    def tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Strain grid, duty per unit strain rate, and holding duty on that grid.

        duty = (kb + Ra·B/kt)·ω/V_supply + Ra·τ_load/(kt·V_supply): the motor's steady state,
        with ω the shaft speed per unit strain rate and τ_load the torque of the pressure that
        holds the strain (eqn 1 for the load, A.3's lead-screw factor for the torque).
        """
        p, fam = self.pump, self.fam
        strain = np.linspace(0.0, self.max_strain, TABLE_POINTS)
        slope = fam.volume_slope(strain)
        screw_m_per_rad = p.lead_m_per_rev / (2.0 * math.pi)
        shaft_speed_per_rate = slope / (p.syringe_area_m2 * screw_m_per_rad)
        volts_per_speed = (
            p.back_emf_v_s_per_rad + p.resistance_ohm * p.damping_nm_s_per_rad / p.torque_constant_nm_per_a
        )
        pressure = self.elastic_pressure_pa_per_strain * strain + self.load_n * fam.geometry.length_m / slope
        torque = pressure * p.load_torque_per_pa
        duty_per_rate = volts_per_speed * shaft_speed_per_rate / p.supply_v
        holding_duty = p.resistance_ohm * torque / (p.torque_constant_nm_per_a * p.supply_v)
        return strain, duty_per_rate, holding_duty
