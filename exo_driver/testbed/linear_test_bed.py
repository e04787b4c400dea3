"""The report's linear test bed (section 3.2): syringe pump, one FAM, a hanging load.

The plant the controllers of section 4 were tuned on. The controller runs at 100 Hz; inside
each control period the pump is integrated in sub-steps of at most 1 ms, the FAM strain
following the fluid volume through a volume–strain model and the syringe pressure following
the strain (elastic bladder plus the hanging load by virtual work, eqn 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from exo_driver.model.fam import (
    DYNAMIC_CORRECTION,
    ELASTIC_PRESSURE_PA_PER_STRAIN,
    OVERFILL_PRESSURE_PA_PER_M3,
    DynamicallyCorrected,
    FixedEndFAM,
    VolumeScaled,
    VolumeStrainModel,
)
from exo_driver.model.pump import PumpParameters, SyringePump

#: Section 3.2.2: the linear potentiometer's resolution (m) over the 54 mm FAM.
POTENTIOMETER_RESOLUTION_M = 1.27e-5


@dataclass(frozen=True)
class TestBedOptions:
    """What varies between the report's friction-free simulation and a realistic rig."""

    __test__ = False  # not a pytest test class, despite the name

    pump: PumpParameters = PumpParameters()
    hanging_load_n: float = 0.0
    #: Scale strain by section 3.4.2's 1.35 (None: the quasi-static fixed-end model).
    dynamic_correction: float | None = DYNAMIC_CORRECTION
    #: The true FAM's strain per volume against the nominal model's (1: the model is exact).
    strain_per_volume_scale: float = 1.0
    elastic_pressure_pa_per_strain: float = ELASTIC_PRESSURE_PA_PER_STRAIN
    #: Standard deviation of the strain sensor's noise (strain); 0 for the report's simulation.
    sensor_noise: float = 0.0
    #: Quantise readings to the potentiometer's resolution.
    quantise: bool = False
    control_period_s: float = 0.01
    substeps_per_tick: int = 10


class LinearTestBed:
    """Pump + FAM + hanging load; `apply(duty)` advances the plant one control period."""

    def __init__(self, options: TestBedOptions | None = None, seed: int | None = None) -> None:
        self.options = o = options or TestBedOptions()
        if o.substeps_per_tick < 1:
            raise ValueError("substeps_per_tick must be at least 1")
        if not o.hanging_load_n >= 0:
            raise ValueError(f"hanging load must be >= 0 N, got {o.hanging_load_n}")
        model: VolumeStrainModel = FixedEndFAM()
        if o.dynamic_correction is not None:
            model = DynamicallyCorrected(model, o.dynamic_correction)
        if o.strain_per_volume_scale != 1.0:
            model = VolumeScaled(model, o.strain_per_volume_scale)
        self.fam = model
        self._rng = np.random.default_rng(seed)
        self._pump = SyringePump(o.pump, o.control_period_s / o.substeps_per_tick)
        self.reset()

    def reset(self) -> None:
        self.strain = 0.0
        self.time_s = 0.0
        self._pump.reset()

    @property
    def piston_m(self) -> float:
        return self._pump.piston_m

    @property
    def volume_change_m3(self) -> float:
        return self.piston_m * self.options.pump.syringe_area_m2

    @property
    def pressure_pa(self) -> float:
        return self.syringe_pressure(self.strain, self.volume_change_m3)

    def measure(self) -> float:
        """The strain sensor's reading: truth plus noise, optionally quantised."""
        o = self.options
        reading = self.strain
        if o.sensor_noise:
            reading += float(self._rng.normal(0.0, o.sensor_noise))
        if o.quantise:
            step = POTENTIOMETER_RESOLUTION_M / self.fam.geometry.length_m
            reading = round(reading / step) * step
        return reading

    def apply(self, duty: float) -> None:
        """Hold PWM `duty` for one control period."""
        pump, o = self._pump, self.options
        area = o.pump.syringe_area_m2
        for _ in range(o.substeps_per_tick):
            pump.substep(duty, self.syringe_pressure(self.strain, pump.piston_m * area))
            self.strain = self._strain_at(pump.piston_m * area)
        self.time_s += o.control_period_s

    def _strain_at(self, volume_m3: float) -> float:
        fam = self.fam
        if volume_m3 <= 0.0:
            return 0.0
        if volume_m3 >= fam.max_volume_change:
            return fam.max_strain
        guess = min(max(self.strain, 1e-6), fam.max_strain * 0.999)
        strain = fam.refine_strain(volume_m3, guess)
        if not 0.0 <= strain <= fam.max_strain or abs(strain - guess) > 1e-3:
            strain = fam.strain_from_volume(volume_m3)
        return strain

    def syringe_pressure(self, strain: float, volume_m3: float) -> float:
        """Syringe gauge pressure: bladder elasticity, the hanging load, any overfill."""
        o, fam = self.options, self.fam
        if volume_m3 <= 0.0:
            return 0.0
        pressure = o.elastic_pressure_pa_per_strain * strain
        if o.hanging_load_n:
            pressure += fam.load_pressure(strain, o.hanging_load_n)
        overfill = volume_m3 - fam.max_volume_change
        if overfill > 0.0:
            pressure += OVERFILL_PRESSURE_PA_PER_M3 * overfill
        return pressure
