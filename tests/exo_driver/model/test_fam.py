"""FAM volume–strain models against the report (section 3.3, appendix A.7)."""

import cmath

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_driver.model.fam import (
    DYNAMIC_CORRECTION,
    DynamicallyCorrected,
    FAMRangeError,
    FixedEndFAM,
    IdealFAM,
    TonduFAM,
    VolumeScaled,
    strain_from_syringe_displacement,
    syringe_volume,
)

MODELS = [IdealFAM(), TonduFAM(), FixedEndFAM(), DynamicallyCorrected(FixedEndFAM())]


def appendix_a7_strain(displacement_m: float) -> float:
    """The report's closed form for a 10 mm syringe radius, transcribed from appendix A.7."""
    d = complex(displacement_m)
    w = (5.6883 * d + cmath.sqrt((5.6883 * d - 0.010049) ** 2 - 0.0058467) - 0.010049) ** (1 / 3)
    return ((-0.090075 - 0.15602j) / w - w * (0.5 - 0.86603j) + 0.75309).real


@pytest.mark.parametrize("displacement_mm", np.linspace(2, 12, 21))
def test_fixed_end_matches_the_reports_closed_form_within_one_percent(displacement_mm):
    ours = strain_from_syringe_displacement(FixedEndFAM(), displacement_mm / 1000, syringe_radius_m=0.010)
    theirs = appendix_a7_strain(displacement_mm / 1000)
    assert ours == pytest.approx(theirs, rel=0.01)


def test_ideal_and_tondu_predict_more_strain_than_fixed_end_at_the_same_volume():
    fixed = FixedEndFAM()
    for model in (IdealFAM(), TonduFAM()):
        volumes = np.linspace(0.05, 0.95, 19) * model.max_volume_change
        assert np.all(model.strain_from_volume(volumes) > fixed.strain_from_volume(volumes)), model.name


def test_vectorised_and_scalar_answers_agree():
    model = FixedEndFAM()
    volumes = np.linspace(0, model.max_volume_change, 50)
    batch = model.strain_from_volume(volumes)
    assert isinstance(batch, np.ndarray) and batch.shape == (50,)
    assert [model.strain_from_volume(float(v)) for v in volumes] == pytest.approx(list(batch), abs=1e-14)
    assert isinstance(model.strain_from_volume(1e-6), float)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
@settings(max_examples=200, deadline=None)
@given(fraction=st.floats(0.0, 0.999))
def test_strain_from_volume_inverts_volume_change(model, fraction):
    """Up to just short of the peak; at the peak itself dV/dε = 0 and only the volume is exact."""
    strain = fraction * model.max_strain
    assert model.strain_from_volume(model.volume_change(strain)) == pytest.approx(strain, abs=1e-9)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
@settings(max_examples=200, deadline=None)
@given(fraction=st.floats(0.0, 1.0))
def test_volume_change_inverts_strain_from_volume(model, fraction):
    dv = fraction * model.max_volume_change
    assert model.volume_change(model.strain_from_volume(dv)) == pytest.approx(dv, abs=1e-12 * model.max_volume_change)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_the_inverse_stays_on_the_physical_branch(model):
    """Volume is not monotone past the maximum contraction: no answer may come from there."""
    volumes = np.linspace(0, model.max_volume_change, 2001)
    strains = model.strain_from_volume(volumes)
    assert np.all((strains >= 0) & (strains <= model.max_strain))
    assert np.all(np.diff(strains) > 0)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_past_the_maximum_contraction_is_a_clear_error(model):
    with pytest.raises(FAMRangeError, match="maximum contraction"):
        model.strain_from_volume(model.max_volume_change * 1.01)
    with pytest.raises(FAMRangeError, match="maximum contraction"):
        model.volume(model.max_strain + 0.01)
    with pytest.raises(FAMRangeError):
        model.strain_from_volume(-1e-7)
    with pytest.raises(FAMRangeError):
        model.strain_from_volume(np.array([1e-7, np.nan]))


def test_maximum_contraction_is_where_the_volume_peaks():
    # The ideal FAM's classic limit: cos α = 1/√3, i.e. 1 − ε = 1/(√3 cos α0).
    assert IdealFAM().max_strain == pytest.approx(1 - 1 / (np.sqrt(3) * np.cos(np.radians(26.5))), rel=1e-9)
    for model in MODELS:
        assert model.volume_slope(model.max_strain) == pytest.approx(0, abs=1e-12)


def test_dynamic_correction_scales_strain_by_1_35():
    static, dynamic = FixedEndFAM(), DynamicallyCorrected(FixedEndFAM())
    volumes = np.linspace(1e-7, static.max_volume_change, 10)
    assert dynamic.strain_from_volume(volumes) == pytest.approx(DYNAMIC_CORRECTION * static.strain_from_volume(volumes))


def test_ideal_force_follows_eqn_5():
    model = IdealFAM()
    a, b = 3 / np.tan(np.radians(26.5)) ** 2, 1 / np.sin(np.radians(26.5)) ** 2
    expected = np.pi * 0.004**2 * 200e3 * (a * 0.9**2 - b)
    assert model.force(0.1, 200e3) == pytest.approx(expected)
    assert model.force(model.max_strain, 200e3) == pytest.approx(0, abs=1e-9)  # no pull at full contraction
    assert model.pressure_for_force(0.1, model.force(0.1, 123e3)) == pytest.approx(123e3)


def test_load_pressure_agrees_with_eqn_5_for_the_ideal_model():
    """Virtual work on the ideal volume is exactly how eqn 5 was derived."""
    model = IdealFAM()
    assert model.load_pressure(0.15, 5.26) == pytest.approx(model.pressure_for_force(0.15, 5.26))


def test_syringe_volume_is_area_times_displacement():
    assert syringe_volume(0.01, 0.01) == pytest.approx(np.pi * 1e-4 * 0.01)


def test_refine_strain_converges_from_a_nearby_guess():
    model = FixedEndFAM()
    exact = model.strain_from_volume(2e-6)
    assert model.refine_strain(2e-6, exact + 1e-3) == pytest.approx(exact, abs=1e-10)


@settings(max_examples=50, deadline=None)
@given(st.floats(0.0, 0.4), st.floats(0.5, 2.0))
def test_a_volume_scaled_fam_reaches_each_strain_with_1_over_x_of_the_volume(strain, factor):
    """The plant-gain error of the experiments: strain per volume × factor, same contraction."""
    nominal = DynamicallyCorrected(FixedEndFAM())
    scaled = VolumeScaled(nominal, factor)
    assert scaled.max_strain == pytest.approx(nominal.max_strain)
    assert scaled.strain_from_volume(nominal.volume_change(strain) / factor) == pytest.approx(strain, abs=1e-9)
    assert scaled.volume_slope(strain) == pytest.approx(nominal.volume_slope(strain) / factor)


def test_a_scale_factor_must_be_positive():
    with pytest.raises(ValueError, match="strain-per-volume factor"):
        VolumeScaled(FixedEndFAM(), 0.0)
