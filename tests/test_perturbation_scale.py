"""Real MarsGRAM profiles at another perturbation scale (``gram:PATH,rpscale=K``), and the
nominal truth of the thermal and density-scale knobs (what ``--gamma0 auto`` trims on)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rhoguide.atmosphere import MarsAtmosphere
from rhoguide.atmosphere.base import TRUTH_GRID
from rhoguide.atmosphere.mars import CLIP_HIGH, CLIP_LOW, relative_sigma
from rhoguide.atmosphere.marsgram import profile_table
from rhoguide.campaign.dispersions import (
    DispersionSpec,
    draw,
    parse_dispersions,
    rescale_perturbation,
    source_tag,
    truth_table,
)
from rhoguide.campaign.truth import nominal_truth, truth_site
from rhoguide.errors import ConfigError
from rhoguide.mission import Mission


def _profile(seed: int = 3):
    """A MarsGRAM-like profile at perturbation scale 1: the built-in model's mean and sigma,
    a random deviation of GRAM's split form, on a 1 km file grid."""
    h = np.arange(0.0, 131e3, 1e3)
    mean = MarsAtmosphere(rpscale=0.0).table()
    m = np.exp(np.interp(h, mean.grid.values, np.log(mean.density)))
    s = relative_sigma(h)
    z = 0.5 * np.random.default_rng(seed).standard_normal(h.size)
    x = np.where(z >= 0, z * s, z * s / (1 + s))
    return profile_table(h, m * (1 + x), mean_density=m, sigma=s, temperature=np.full(h.size,
                                                                                      190.0))


def test_rescaling_is_grams_rpscale_on_the_same_perturbation():
    t = _profile()
    x1 = t.density / t.mean_density - 1.0
    for k in (0.0, 0.5, 1.0, 2.0):
        r = rescale_perturbation(t, k)
        xk = r.density / r.mean_density - 1.0
        # GRAM's split transform is linear in rpscale for a fixed z: x_K = K x_1 wherever the
        # clip [0.1, 10] of 1 + x is not reached (it is not for this profile of half-sigma
        # deviations); 1e-12 is round-off of the inverse-then-forward transform
        assert np.all((1 + xk > CLIP_LOW) & (1 + xk < CLIP_HIGH))
        np.testing.assert_allclose(xk, k * x1, rtol=0, atol=1e-12)
        # the ideal-gas law and the temperature of the profile are kept
        np.testing.assert_allclose(r.pressure / (r.density * r.temperature),
                                   t.pressure / (t.density * t.temperature), rtol=1e-12)
        np.testing.assert_array_equal(r.temperature, t.temperature)
        np.testing.assert_array_equal(r.perturbation, t.perturbation)
        assert r.rpscale == k
    np.testing.assert_allclose(rescale_perturbation(t, 0.0).density, t.mean_density, rtol=1e-14)
    np.testing.assert_allclose(rescale_perturbation(t, 1.0).density, t.density, rtol=1e-14)


def test_rescaling_clips_as_gram_does():
    t = _profile()
    big = dataclasses.replace(t, perturbation=np.full_like(t.perturbation, -40.0))
    r = rescale_perturbation(big, 2.0)
    np.testing.assert_allclose(r.density, CLIP_LOW * t.mean_density, rtol=1e-12)


def test_a_profile_without_a_mean_cannot_be_rescaled():
    t = _profile()
    bare = profile_table(TRUTH_GRID.values, t.density)
    with pytest.raises(ConfigError, match="no mean profile"):
        rescale_perturbation(bare, 2.0, "file.txt profile 3")


def test_gram_rpscale_spec_parses_names_and_validates(tmp_path):
    path = tmp_path / "LAT00N.txt.gz"
    spec = parse_dispersions(f"gram:{path},rpscale=2")
    assert (spec.kind, spec.gram_path, spec.rpscale) == ("gram", str(path), 2.0)
    assert spec.name == f"gram:{path},rpscale=2" and parse_dispersions(spec.name) == spec
    # without the suffix the spec (and so every stored campaign's config) is as before
    plain = parse_dispersions(f"gram:{path}")
    assert plain.name == f"gram:{path}" and np.isnan(plain.rpscale)
    assert draw(spec, 2, 5).rpscale == 2.0 and np.isnan(draw(plain, 2, 5).rpscale)
    assert draw(spec, 2, 5).noise_seed == draw(plain, 2, 5).noise_seed
    assert source_tag(spec.name) == "LAT00N_rp2" and source_tag(plain.name) == "LAT00N"
    assert source_tag("gram:/x/cpeg-montecarlo-rpscale1.tar.gz,rpscale=0.5") == \
        "cpeg-montecarlo-rpscale1_rp0.5"
    with pytest.raises(ConfigError, match="gram rpscale"):
        parse_dispersions(f"gram:{path},rpscale=3")
    with pytest.raises(ConfigError, match="not a number"):
        parse_dispersions(f"gram:{path},rpscale=two")
    with pytest.raises(ConfigError, match="gram rpscale"):
        DispersionSpec.gram(str(path), rpscale=-1.0)


@pytest.mark.parametrize("name", ["LAT00N.txt.gz", "cpeg-montecarlo-rpscale1.tar.gz"])
def test_real_profiles_at_scale_two_have_twice_the_deviation(name, marsgram_dir):
    plain = parse_dispersions(f"gram:{marsgram_dir / name}")
    two = parse_dispersions(f"gram:{marsgram_dir / name},rpscale=2")
    for i in (0, 7):
        a = truth_table(draw(plain, 2, i), plain, 0.0, 0.0)
        b = truth_table(draw(two, 2, i), two, 0.0, 0.0)
        np.testing.assert_array_equal(a.mean_density, b.mean_density)
        xa, xb = a.density / a.mean_density - 1, b.density / b.mean_density - 1
        unclipped = (1 + xb > CLIP_LOW * (1 + 1e-9)) & (1 + xb < CLIP_HIGH * (1 - 1e-9))
        # linear in the scale (round-off of the split transform and its inverse)
        np.testing.assert_allclose(xb[unclipped], 2 * xa[unclipped], rtol=0, atol=1e-10)
        assert unclipped.mean() > 0.99


def test_nominal_truth_centres_the_thermal_and_scale_knobs():
    lat, lon = truth_site(Mission())
    paper = nominal_truth("paper")
    cold = nominal_truth("uniform:thermal=-0.3..-0.1")
    want = MarsAtmosphere(dust=1.55, wave_offset=2.0, seed=1, rpscale=0.0, latitude=lat,
                          longitude=lon, thermal_offset=-0.2).table()
    np.testing.assert_array_equal(cold.density, want.density)
    # a colder column is thinner aloft: at 60 km by far more than the paper's dust spread
    k = np.searchsorted(paper.grid.values, 60e3)
    assert cold.density[k] < 0.5 * paper.density[k]
    # log-uniform density factor 0.25..1: centre 0.5 on density and pressure, not on T
    half = nominal_truth("uniform:scale=0.25..1")
    np.testing.assert_allclose(half.density, 0.5 * paper.density, rtol=1e-15)
    np.testing.assert_allclose(half.pressure, 0.5 * paper.pressure, rtol=1e-15)
    np.testing.assert_array_equal(half.temperature, paper.temperature)
    np.testing.assert_array_equal(nominal_truth("uniform:scale=0.5..2").density, paper.density)


def test_gram_scale_spec_parses_names_draws_and_validates(tmp_path):
    path = tmp_path / "LAT20N.txt.gz"
    spec = parse_dispersions(f"gram:{path},scale=0.8..1.25")
    assert (spec.kind, spec.gram_path, spec.scale) == ("gram", str(path), (0.8, 1.25))
    assert np.isnan(spec.rpscale)
    assert spec.name == f"gram:{path},scale=0.8..1.25" and parse_dispersions(spec.name) == spec
    # options in either order give one canonical spec (rpscale first)
    both = parse_dispersions(f"gram:{path},scale=1.2,rpscale=2")
    assert both == parse_dispersions(f"gram:{path},rpscale=2,scale=1.2")
    assert both.name == f"gram:{path},rpscale=2,scale=1.2" and both.rpscale == 2.0
    assert source_tag(spec.name) == "LAT20N_sc0.8..1.25"
    assert source_tag(both.name) == "LAT20N_rp2_sc1.2"
    # the factor is log-uniform on the range, from the same variate as the built-in knob's;
    # the noise seed is the unscaled spec's, and an unscaled spec still draws NaN
    plain = parse_dispersions(f"gram:{path}")
    builtin = parse_dispersions("uniform:scale=0.8..1.25")
    fs = np.array([draw(spec, 2, i).density_scale for i in range(400)])
    assert np.all((fs >= 0.8) & (fs <= 1.25))
    # log-uniform: the median is the geometric centre 1.0; 400 draws put the sample median
    # within about 2 / sqrt(400) = 0.1 of the range's log width (0.45) of it
    assert abs(np.log(np.median(fs))) < 0.1 * np.log(1.25 / 0.8)
    assert [draw(spec, 2, i).density_scale for i in range(5)] == \
        [draw(builtin, 2, i).density_scale for i in range(5)]
    assert draw(spec, 2, 5).noise_seed == draw(plain, 2, 5).noise_seed
    assert np.isnan(draw(plain, 2, 5).density_scale)
    assert draw(both, 2, 5).density_scale == 1.2
    for bad, match in ((f"gram:{path},scale=0", "scale low"),
                       (f"gram:{path},scale=2..1", "low > high"),
                       (f"gram:{path},scale=x", "not a number")):
        with pytest.raises(ConfigError, match=match):
            parse_dispersions(bad)


@pytest.mark.parametrize("name", ["LAT20N.txt.gz", "cpeg-montecarlo-rpscale1.tar.gz"])
def test_real_profiles_with_a_column_factor_keep_their_temperature(name, marsgram_dir):
    plain = parse_dispersions(f"gram:{marsgram_dir / name},rpscale=2")
    scaled = parse_dispersions(f"gram:{marsgram_dir / name},rpscale=2,scale=0.8..0.9")
    for i in (0, 7):
        p = draw(scaled, 2, i)
        a = truth_table(draw(plain, 2, i), plain, 0.0, 0.0)
        b = truth_table(p, scaled, 0.0, 0.0)
        assert 0.8 <= p.density_scale <= 0.9
        # density and pressure of every altitude times the one factor (exact but for the
        # product's rounding), the temperature and so P02 / (rho V^2) unchanged
        np.testing.assert_allclose(b.density, p.density_scale * a.density, rtol=1e-15)
        np.testing.assert_allclose(b.pressure, p.density_scale * a.pressure, rtol=1e-15)
        np.testing.assert_array_equal(b.temperature, a.temperature)
    # what --gamma0 auto trims on: the file's mean profile times the range's geometric centre
    np.testing.assert_allclose(nominal_truth(scaled.name).density,
                               np.sqrt(0.8 * 0.9) * nominal_truth(plain.name).density,
                               rtol=1e-15)
