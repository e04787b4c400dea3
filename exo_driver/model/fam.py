"""Volume–strain models of the report's fluidic artificial muscles (section 3.3).

The report's key result is that a FAM's strain follows from the fluid volume pushed into it,
whatever the load. Each model here gives the FAM volume as a function of engineering strain
ε = (l0 − l)/l0 and inverts it exactly on the physical branch (0 ≤ ε ≤ the model's maximum
contraction, where the volume peaks). The formulas use plain arithmetic only, so the same
code serves numpy arrays (vectorised) and Python floats (the plant's hot path).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar, TypeVar

import numpy as np
import numpy.typing as npt

#: A.3's `TorqueApprox = 2300` as the bladder's pressure per unit strain (Pa), docs/models.md.
ELASTIC_PRESSURE_PA_PER_STRAIN = 2300.0 * 100.0
#: Pressure per m³ pushed past the FAM's maximum contraction: the bladder balloons, stiffly.
OVERFILL_PRESSURE_PA_PER_M3 = 5e12
#: Section 3.4.2: dynamic strain is the quasi-static prediction times this factor.
DYNAMIC_CORRECTION = 1.35
#: Syringe radius of the quasi-static tests and appendix A.7's closed form (m).
QUASI_STATIC_SYRINGE_RADIUS_M = 0.010

FloatArray = npt.NDArray[np.float64]
#: A strain, volume or displacement: a float on the plant's hot path, an array when vectorised;
#: each function answers in the kind it was given.
FloatOrArray = TypeVar("FloatOrArray", float, FloatArray)


class FAMRangeError(ValueError):
    """A strain or volume outside the model's physical branch."""


@dataclass(frozen=True)
class FAMGeometry:
    """Table 1 of the report; lengths in metres, braid angle in degrees."""

    length_m: float = 0.054
    radius_m: float = 0.004
    braid_angle_deg: float = 26.5
    bladder_inner_diameter_m: float = 0.00476
    bladder_outer_diameter_m: float = 0.00635

    # Cached: the models evaluate these in the plant's hot path.
    @cached_property
    def rest_volume_m3(self) -> float:
        """Volume of the unpressured cylinder, π r0² l0."""
        return math.pi * self.radius_m**2 * self.length_m

    @cached_property
    def sin2(self) -> float:
        return math.sin(math.radians(self.braid_angle_deg)) ** 2

    @cached_property
    def tan2(self) -> float:
        return math.tan(math.radians(self.braid_angle_deg)) ** 2


class VolumeStrainModel(ABC):
    """A FAM whose volume is a smooth function of strain, increasing up to `max_strain`."""

    name = "FAM"

    def __init__(self, geometry: FAMGeometry | None = None) -> None:
        self.geometry = geometry or FAMGeometry()

    @abstractmethod
    def _volume(self, strain: FloatOrArray) -> FloatOrArray:
        """Volume (m³) at `strain`, plain arithmetic so floats and arrays both work."""

    @abstractmethod
    def _volume_slope(self, strain: FloatOrArray) -> FloatOrArray:
        """dV/dε (m³ per unit strain)."""

    def _volume_and_slope(self, strain: float) -> tuple[float, float]:
        """`_volume` and `_volume_slope` at one strain; a model may share their common terms."""
        return self._volume(strain), self._volume_slope(strain)

    @property
    def _strain_limit(self) -> float:
        """Largest strain at which the geometry still makes sense (search bound)."""
        return 0.95

    # -- public, validated, vectorised -------------------------------------------------

    def volume(self, strain: FloatOrArray) -> FloatOrArray:
        """FAM volume in m³ at `strain` (scalar or array), on the physical branch only."""
        strain = self._check_strain(strain)
        return self._volume(strain)

    def volume_change(self, strain: FloatOrArray) -> FloatOrArray:
        """Volume pushed in to reach `strain`, relative to the unpressured FAM (m³)."""
        strain = self._check_strain(strain)
        return self._volume(strain) - self._rest_volume

    def volume_slope(self, strain: FloatOrArray) -> FloatOrArray:
        """dV/dε at `strain` (m³ per unit strain)."""
        return self._volume_slope(self._check_strain(strain))

    def strain_from_volume(self, volume_change_m3: FloatOrArray) -> FloatOrArray:
        """Exact inverse of `volume_change` on the physical branch (scalar or array)."""
        dv = np.asarray(volume_change_m3, dtype=float)
        tolerance = 1e-12 * self.max_volume_change
        if np.any(~np.isfinite(dv)) or np.any(dv < -tolerance) or np.any(dv > self.max_volume_change + tolerance):
            bad = dv[~np.isfinite(dv) | (dv < -tolerance) | (dv > self.max_volume_change + tolerance)].flat[0]
            raise FAMRangeError(
                f"volume change {bad:.4g} m³ is outside the {self.name} model's range "
                f"0 to {self.max_volume_change:.4g} m³ (strain 0 to {self.max_strain:.4f}, "
                f"its maximum contraction)"
            )
        dv = np.clip(dv, 0.0, self.max_volume_change)
        strain = self._newton(dv)
        if isinstance(volume_change_m3, np.ndarray):
            return strain
        return float(strain)

    def refine_strain(self, volume_change_m3: float, guess: float) -> float:
        """Two Newton steps from a nearby strain: the plant's per-sub-step inverse.

        Between sub-steps the strain moves by at most ~1e-3, so two steps from the previous
        strain land within 1e-10 of the exact answer; no validation and no numpy, so it
        costs a few microseconds instead of the full solver's tens.
        """
        target = self._rest_volume + volume_change_m3
        for _ in range(2):
            volume, slope = self._volume_and_slope(guess)
            guess -= (volume - target) / slope
        return guess

    def load_pressure(self, strain: float, force_n: float) -> float:
        """Pressure (Pa) that holds `force_n` at `strain`, by virtual work (eqn 1).

        F dl = −P dV with dl = −l0 dε gives P = F l0 / (dV/dε); it grows without bound
        towards the maximum contraction, where the FAM can no longer lift the load.
        """
        slope = self._volume_slope(min(strain, self.max_strain * 0.999))
        return force_n * self.geometry.length_m / slope

    @cached_property
    def max_strain(self) -> float:
        """Maximum contraction: the strain at which the volume peaks (dV/dε = 0)."""
        from scipy.optimize import brentq  # once per model (cached): not worth importing at every start

        grid = np.linspace(0.0, self._strain_limit, 2001)
        slope = self._volume_slope(grid)
        falling = np.nonzero(slope <= 0.0)[0]
        if falling.size == 0:
            return self._strain_limit
        k = int(falling[0])
        return float(brentq(self._volume_slope, grid[k - 1], grid[k], xtol=1e-15))

    @cached_property
    def max_volume_change(self) -> float:
        return float(self._volume(self.max_strain) - self._rest_volume)

    # -- internals ----------------------------------------------------------------------

    @cached_property
    def _rest_volume(self) -> float:
        return float(self._volume(0.0))

    @cached_property
    def _table(self) -> tuple[FloatArray, FloatArray]:
        strains = np.linspace(0.0, self.max_strain, 257)
        return self._volume(strains) - self._rest_volume, strains

    def _check_strain(self, strain: FloatOrArray) -> FloatOrArray:
        values = np.asarray(strain, dtype=float)
        if np.any(~np.isfinite(values)) or np.any(values < 0.0) or np.any(values > self.max_strain * (1 + 1e-12)):
            raise FAMRangeError(
                f"strain outside the {self.name} model's range 0 to {self.max_strain:.4f} (its maximum contraction)"
            )
        if isinstance(strain, np.ndarray):
            return values
        return float(strain)

    def _newton(self, dv: FloatArray) -> FloatArray:
        """Safeguarded Newton on the monotone branch, started from a table bracket."""
        volumes, strains = self._table
        k = np.clip(np.searchsorted(volumes, dv), 1, len(volumes) - 1)
        lo, hi = strains[k - 1], strains[k]
        x = np.interp(dv, volumes, strains)
        for _ in range(40):
            residual = self._volume(x) - self._rest_volume - dv
            lo = np.where(residual < 0, x, lo)
            hi = np.where(residual > 0, x, hi)
            slope = self._volume_slope(x)
            with np.errstate(divide="ignore", invalid="ignore"):
                step = np.where(slope > 0, residual / slope, np.inf)
            proposal = x - step
            inside = (proposal > lo) & (proposal < hi)
            new_x = np.where(inside, proposal, 0.5 * (lo + hi))
            if np.all(np.abs(new_x - x) <= 1e-15):
                return new_x
            x = new_x
        return x


class IdealFAM(VolumeStrainModel):
    """Perfect cylinder with a pantographic braid over its whole length (eqns 2–5)."""

    name = "ideal"

    def _volume(self, strain: FloatOrArray) -> FloatOrArray:
        g = self.geometry
        x = 1.0 - strain
        return g.rest_volume_m3 * (x / g.sin2 - x * x * x / g.tan2)

    def _volume_slope(self, strain: FloatOrArray) -> FloatOrArray:
        g = self.geometry
        x = 1.0 - strain
        return g.rest_volume_m3 * (-1.0 / g.sin2 + 3.0 * x * x / g.tan2)

    def force(self, strain: FloatOrArray, pressure_pa: float) -> FloatOrArray:
        """Eqn 5: tensile force (N) at `strain` under gauge pressure `pressure_pa`."""
        g = self.geometry
        strain = self._check_strain(strain)
        a, b = 3.0 / g.tan2, 1.0 / g.sin2
        x = 1.0 - strain
        return math.pi * g.radius_m**2 * pressure_pa * (a * x * x - b)

    def pressure_for_force(self, strain: FloatOrArray, force_n: float) -> FloatOrArray:
        """Eqn 5 inverted: the pressure (Pa) that makes the FAM pull `force_n` at `strain`."""
        return force_n / self.force(strain, 1.0)


class TonduFAM(VolumeStrainModel):
    """Tondu's cylindrico-conical FAM (eqns 6–11): a cylinder between two frustums.

    The cones have length l_c = k_c ε l0; the radius follows the pantograph with the total
    length. The frustum volume is the geometric π l_c (R² + R r + r²)/3 (docs/models.md).
    """

    name = "Tondu"

    def __init__(self, geometry: FAMGeometry | None = None, cone_factor: float = 0.5) -> None:
        super().__init__(geometry)
        if not cone_factor > 0:
            raise ValueError(f"cone_factor must be > 0, got {cone_factor}")
        self.cone_factor = cone_factor

    @property
    def _strain_limit(self) -> float:
        return min(0.95, 1.0 / (1.0 + 2.0 * self.cone_factor))

    def _parts(
        self, strain: FloatOrArray
    ) -> tuple[FloatOrArray, float, FloatOrArray, FloatOrArray, FloatOrArray, FloatOrArray]:
        g = self.geometry
        x = 1.0 - strain
        c2 = 1.0 - g.sin2
        r2 = g.radius_m**2 / g.sin2 * (1.0 - x * x * c2)
        r = r2**0.5
        cone = self.cone_factor * strain * g.length_m
        cylinder = g.length_m * x - 2.0 * cone
        return x, c2, r2, r, cone, cylinder

    def _volume(self, strain: FloatOrArray) -> FloatOrArray:
        r0 = self.geometry.radius_m
        _, _, r2, r, cone, cylinder = self._parts(strain)
        return math.pi * r2 * cylinder + 2.0 * math.pi * cone / 3.0 * (r2 + r * r0 + r0 * r0)

    def _volume_slope(self, strain: FloatOrArray) -> FloatOrArray:
        g = self.geometry
        r0 = g.radius_m
        x, c2, r2, r, cone, cylinder = self._parts(strain)
        dr2 = g.radius_m**2 / g.sin2 * 2.0 * x * c2
        dr = dr2 / (2.0 * r)
        dcone = self.cone_factor * g.length_m
        dcylinder = -g.length_m - 2.0 * dcone
        cylinder_part = math.pi * (dr2 * cylinder + r2 * dcylinder)
        cone_part = 2.0 * math.pi / 3.0 * (dcone * (r2 + r * r0 + r0 * r0) + cone * (dr2 + dr * r0))
        return cylinder_part + cone_part


class FixedEndFAM(VolumeStrainModel):
    """The report's fixed-end cylindrical model (eqns 12–14).

    Ends of length l_n = 2.5 r0 swell without shortening; only the centre is a pantograph,
    but the whole length is a cylinder of the centre's radius.
    """

    name = "fixed-end"

    def __init__(self, geometry: FAMGeometry | None = None, end_length_factor: float = 2.5) -> None:
        super().__init__(geometry)
        self.end_length_m = end_length_factor * self.geometry.radius_m
        if not 0 <= 2 * self.end_length_m < self.geometry.length_m:
            raise ValueError("the fixed ends must be shorter than the FAM")

    @property
    def _strain_limit(self) -> float:
        g = self.geometry
        return min(0.95, 1.0 - 2.0 * self.end_length_m / g.length_m)

    def _centre_ratio(self, x: FloatOrArray) -> FloatOrArray:
        g = self.geometry
        return (g.length_m * x - 2.0 * self.end_length_m) / (g.length_m - 2.0 * self.end_length_m)

    def _volume(self, strain: FloatOrArray) -> FloatOrArray:
        g = self.geometry
        x = 1.0 - strain
        q = self._centre_ratio(x)
        return g.rest_volume_m3 * x * (1.0 / g.sin2 - q * q / g.tan2)

    def _volume_slope(self, strain: FloatOrArray) -> FloatOrArray:
        g = self.geometry
        x = 1.0 - strain
        q = self._centre_ratio(x)
        dq_dx = g.length_m / (g.length_m - 2.0 * self.end_length_m)
        dv_dx = g.rest_volume_m3 * ((1.0 / g.sin2 - q * q / g.tan2) - x * 2.0 * q * dq_dx / g.tan2)
        return -dv_dx

    def _volume_and_slope(self, strain: float) -> tuple[float, float]:
        # The two formulas above with their common terms computed once (the same operations,
        # so the same numbers): the plant's Newton step needs both at every update.
        g = self.geometry
        x = 1.0 - strain
        q = self._centre_ratio(x)
        bracket = 1.0 / g.sin2 - q * q / g.tan2
        dq_dx = g.length_m / (g.length_m - 2.0 * self.end_length_m)
        return g.rest_volume_m3 * x * bracket, -(g.rest_volume_m3 * (bracket - x * 2.0 * q * dq_dx / g.tan2))


class _Scaled(VolumeStrainModel):
    """Another model with one positive factor applied; the subclasses say to what."""

    what: ClassVar[str]

    def __init__(self, model: VolumeStrainModel, factor: float, name: str) -> None:
        super().__init__(model.geometry)
        if not factor > 0:
            raise ValueError(f"{self.what} factor must be > 0, got {factor}")
        self.model, self.factor, self.name = model, factor, name


class DynamicallyCorrected(_Scaled):
    """A model whose strain is scaled by `factor` (section 3.4.2's dynamic correction)."""

    what = "correction"

    def __init__(self, model: VolumeStrainModel, factor: float = DYNAMIC_CORRECTION) -> None:
        super().__init__(model, factor, f"{model.name} ×{factor:g}")

    @property
    def _strain_limit(self) -> float:
        return self.model._strain_limit * self.factor

    def _volume(self, strain: FloatOrArray) -> FloatOrArray:
        return self.model._volume(strain / self.factor)

    def _volume_slope(self, strain: FloatOrArray) -> FloatOrArray:
        return self.model._volume_slope(strain / self.factor) / self.factor

    def _volume_and_slope(self, strain: float) -> tuple[float, float]:
        volume, slope = self.model._volume_and_slope(strain / self.factor)
        return volume, slope / self.factor


class VolumeScaled(_Scaled):
    """A FAM that reaches every strain of `model` with 1/`factor` of its volume.

    Its strain per volume (dε/dV at a given strain) is `factor` times the model's: the
    plant-gain error of the experiments, since the volume–strain relation is exactly what a
    model-based controller inverts. Maximum contraction is unchanged.
    """

    what = "strain-per-volume"

    def __init__(self, model: VolumeStrainModel, factor: float) -> None:
        super().__init__(model, factor, f"{model.name}, strain per volume ×{factor:g}")

    @property
    def _strain_limit(self) -> float:
        return self.model._strain_limit

    def _volume(self, strain: FloatOrArray) -> FloatOrArray:
        return self.model._volume(strain) / self.factor

    def _volume_slope(self, strain: FloatOrArray) -> FloatOrArray:
        return self.model._volume_slope(strain) / self.factor


def syringe_volume(
    displacement_m: FloatOrArray, syringe_radius_m: float = QUASI_STATIC_SYRINGE_RADIUS_M
) -> FloatOrArray:
    """Eqn 9: volume (m³) ejected by a plunger moved `displacement_m`."""
    return math.pi * syringe_radius_m**2 * displacement_m


def strain_from_syringe_displacement(
    model: VolumeStrainModel,
    displacement_m: FloatOrArray,
    syringe_radius_m: float = QUASI_STATIC_SYRINGE_RADIUS_M,
) -> FloatOrArray:
    """Strain reached when a syringe of `syringe_radius_m` pushes its plunger `displacement_m`."""
    return model.strain_from_volume(syringe_volume(displacement_m, syringe_radius_m))
