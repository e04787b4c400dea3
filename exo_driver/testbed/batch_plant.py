"""N linear test beds stepped at once as arrays: the batch counterpart of `LinearTestBed`.

Each trial keeps its own plant (the seeded spread of `plant_options`), its own FAM (a plant-gain
error) and its own sensor-noise stream, drawn from the same generator as the scalar test bed's.
Every formula is the scalar plant's, element by element in the same order (the FAM's inverse
is the same two Newton steps from the previous strain), so each trial's numbers are the scalar
path's to the last bit; the scalar plant's branches become masks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from exo_driver.model.fam import OVERFILL_PRESSURE_PA_PER_M3, DynamicallyCorrected, FixedEndFAM, VolumeStrainModel
from exo_driver.testbed.batch_constants import ONE, ZERO
from exo_driver.testbed.batch_pump import BatchPump
from exo_driver.testbed.linear_test_bed import POTENTIOMETER_RESOLUTION_M, LinearTestBed, TestBedOptions

#: The scalar plant's floor under its Newton guess, and how far two Newton steps may move it.
_LEAST_GUESS, _NEWTON_TRUST = np.array(1e-6), np.array(1e-3)


class BatchFAM:
    """Each trial's FAM: the test bed's fixed-end model (× the dynamic correction), scaled by each
    trial's strain per volume, its volume and slope evaluated together.

    The formulas are `FixedEndFAM`'s, `DynamicallyCorrected`'s and `VolumeScaled`'s, operation for
    operation; only the terms the volume and its slope share are computed once. A scale of 1
    divides exactly, so an unscaled trial gets the unscaled model's numbers.
    """

    def __init__(self, nominal: VolumeStrainModel, models: Sequence[VolumeStrainModel], scales: np.ndarray) -> None:
        correction = nominal.factor if isinstance(nominal, DynamicallyCorrected) else None
        fixed_end = nominal.model if isinstance(nominal, DynamicallyCorrected) else nominal
        if not isinstance(fixed_end, FixedEndFAM):
            raise ValueError(f"the batch FAM is the test bed's fixed-end model, not {nominal.name}")
        g = fixed_end.geometry
        # Constants as 0-d arrays (see batch_constants).
        self._correction = None if correction is None else np.array(correction)
        self._negative_correction = None if correction is None else np.array(-correction)
        self._length_m, self._rest_volume_m3, self._tan2 = (
            np.array(g.length_m),
            np.array(g.rest_volume_m3),
            np.array(g.tan2),
        )
        self._inverse_sin2 = np.array(1.0 / g.sin2)
        self._ends_m = np.array(2.0 * fixed_end.end_length_m)
        self._centre_m = np.array(g.length_m - 2.0 * fixed_end.end_length_m)
        # x·2·q·c is computed as x·q·2c: doubling is exact, so the product is the same number.
        self._twice_centre_slope = np.array(2.0 * (g.length_m / (g.length_m - 2.0 * fixed_end.end_length_m)))
        self._models = models
        self._scales = scales if np.any(scales != 1.0) else None
        self.rest_volume = np.array([m._rest_volume for m in models])
        self.max_strain = np.array([m.max_strain for m in models])
        self.max_volume_change = np.array([m.max_volume_change for m in models])
        #: Where the scalar plant caps its Newton guess and its load pressure's slope.
        self.near_max_strain = self.max_strain * 0.999

    def volume_and_slope(self, strain: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each trial's FAM volume (m³) and dV/dε at `strain`."""
        x, q, bracket = self._terms(strain)
        volume = self._rest_volume_m3 * x * bracket
        slope = self._slope(x, q, bracket)
        if self._scales is not None:
            volume = volume / self._scales
        return volume, slope

    def slope(self, strain: np.ndarray) -> np.ndarray:
        """Each trial's dV/dε at `strain`."""
        return self._slope(*self._terms(strain))

    def _terms(self, strain: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The fixed-end model's x = 1 − ε, centre ratio q and bracket 1/sin² − q²/tan²."""
        if self._correction is not None:
            strain = strain / self._correction
        x = ONE - strain
        q = (self._length_m * x - self._ends_m) / self._centre_m
        return x, q, self._inverse_sin2 - q * q / self._tan2

    def _slope(self, x: np.ndarray, q: np.ndarray, bracket: np.ndarray) -> np.ndarray:
        slope = self._rest_volume_m3 * (bracket - x * q * self._twice_centre_slope / self._tan2)
        # dV/dε = −dV/dx (÷ the correction): the sign folded into the divisor, which is exact.
        slope = -slope if self._negative_correction is None else slope / self._negative_correction
        return slope if self._scales is None else slope / self._scales

    def refine_strain(self, volume_change_m3: np.ndarray, guess: np.ndarray) -> np.ndarray:
        """`VolumeStrainModel.refine_strain` for every trial: two Newton steps from `guess`."""
        target = self.rest_volume + volume_change_m3
        for _ in range(2):
            volume, slope = self.volume_and_slope(guess)
            guess = guess - (volume - target) / slope
        return guess

    def exact_strain(self, trial: int, volume_change_m3: float) -> float:
        """The full solver of one trial's model, for a sub-step the two Newton steps do not trust."""
        return self._models[trial].strain_from_volume(volume_change_m3)


class BatchTestBed:
    """N test beds; `measure(k)` reads every sensor at tick k, `apply(duty)` holds the duties a period."""

    def __init__(self, options: Sequence[TestBedOptions], seeds: Sequence[int | None], ticks: int) -> None:
        first = options[0]
        for o in options:
            if (o.dynamic_correction, o.control_period_s, o.substeps_per_tick) != (
                first.dynamic_correction,
                first.control_period_s,
                first.substeps_per_tick,
            ):
                raise ValueError("a batch shares one dynamic correction, control period and sub-step count")
        self.options = options
        # The scalar test bed builds (and validates) each FAM: once per distinct model here.
        fams: dict[tuple, VolumeStrainModel] = {}
        for o in options:
            if self._fam_key(o) not in fams:
                fams[self._fam_key(o)] = LinearTestBed(o).fam
        models = [fams[self._fam_key(o)] for o in options]
        nominal = LinearTestBed(replace(first, strain_per_volume_scale=1.0)).fam
        self.fam = BatchFAM(nominal, models, np.array([o.strain_per_volume_scale for o in options]))
        self._pump = BatchPump([o.pump for o in options], first.control_period_s / first.substeps_per_tick)
        self._area = np.array([o.pump.syringe_area_m2 for o in options])
        self._elastic = np.array([o.elastic_pressure_pa_per_strain for o in options])
        load_n = np.array([o.hanging_load_n for o in options])
        self._any_load = bool(load_n.any())
        #: F·L of the load's virtual work, per trial, as the scalar `load_pressure` multiplies it.
        self._load_moment = load_n * nominal.geometry.length_m
        self._noise = _sensor_noise(options, seeds, ticks)
        self._quantise = np.array([o.quantise for o in options])
        self._any_quantise, self._all_quantise = bool(self._quantise.any()), bool(self._quantise.all())
        self._resolution = np.array(POTENTIOMETER_RESOLUTION_M / nominal.geometry.length_m)
        self._substeps = first.substeps_per_tick
        # The plant at rest: every FAM empty (volume 0), none full.
        self.strain = np.zeros(len(options))
        self._volume = np.zeros(len(options))
        self._empty: np.ndarray | None = np.ones(len(options), dtype=bool)
        self._full: np.ndarray | None = None

    @staticmethod
    def _fam_key(o: TestBedOptions) -> tuple:
        return o.dynamic_correction, o.strain_per_volume_scale

    def measure(self, tick: int) -> np.ndarray:
        """Every strain sensor's reading: truth plus that trial's noise draw, optionally quantised.

        `np.rint` is `np.round` to no decimals (round half to even, as Python's `round`).
        """
        reading = self.strain if self._noise is None else self.strain + self._noise[tick]
        if self._all_quantise:
            return np.rint(reading / self._resolution) * self._resolution
        if self._any_quantise:
            reading = np.where(self._quantise, np.rint(reading / self._resolution) * self._resolution, reading)
        return reading

    def apply(self, duty: np.ndarray) -> None:
        """Hold each trial's PWM duty for one control period."""
        pump = self._pump
        pump.set_duty(duty)
        for _ in range(self._substeps):
            pump.substep(self._pressure())
            self._follow_volume(pump.piston_m * self._area)

    def _follow_volume(self, volume_m3: np.ndarray) -> None:
        """The FAMs' strains at their new volumes; which FAMs are empty, which full (None: none).

        Masks are counted first and applied only where some trial needs them; `np.copyto` with
        a mask picks the same elements as `np.where`.
        """
        fam = self.fam
        guess = np.minimum(np.maximum(self.strain, _LEAST_GUESS), fam.near_max_strain)
        strain = fam.refine_strain(volume_m3, guess)
        empty, full = volume_m3 <= ZERO, volume_m3 >= fam.max_volume_change
        trusted = (strain >= ZERO) & (strain <= fam.max_strain) & (np.abs(strain - guess) <= _NEWTON_TRUST)
        if np.count_nonzero(trusted) < len(trusted):
            for trial in np.flatnonzero(~(trusted | empty | full)):
                strain[trial] = fam.exact_strain(int(trial), float(volume_m3[trial]))
        self._empty = empty if np.count_nonzero(empty) else None
        self._full = full if np.count_nonzero(full) else None
        if self._full is not None:
            np.copyto(strain, fam.max_strain, where=full)
        if self._empty is not None:
            np.copyto(strain, ZERO, where=empty)
        self.strain, self._volume = strain, volume_m3

    def _pressure(self) -> np.ndarray:
        """Syringe gauge pressure: bladder elasticity, the hanging load, any overfill."""
        strain = self.strain
        pressure = self._elastic * strain
        if self._any_load:  # an unloaded trial adds exactly 0
            pressure = pressure + self._load_moment / self.fam.slope(np.minimum(strain, self.fam.near_max_strain))
        if self._full is not None:  # only a full FAM can be overfilled
            overfill = self._volume - self.fam.max_volume_change
            np.copyto(pressure, pressure + OVERFILL_PRESSURE_PA_PER_M3 * overfill, where=overfill > ZERO)
        # An empty FAM's strain is 0, so without a load its pressure is 0 already.
        if self._any_load and self._empty is not None:
            np.copyto(pressure, ZERO, where=self._empty)
        return pressure


def _sensor_noise(options: Sequence[TestBedOptions], seeds: Sequence[int | None], ticks: int) -> np.ndarray | None:
    """Each trial's noise, one draw per tick from a generator seeded as the scalar test bed's.

    A Generator's array of `ticks` normal draws equals the same number of successive single
    draws (tested), so a trial's readings are the scalar test bed's. None: no trial is noisy.
    """
    if not any(o.sensor_noise for o in options):
        return None
    noise = np.zeros((ticks, len(options)))
    for trial, (o, seed) in enumerate(zip(options, seeds, strict=True)):
        if o.sensor_noise:
            noise[:, trial] = np.random.default_rng(seed).normal(0.0, o.sensor_noise, size=ticks)
    return noise
