"""The thermal-structure knob of the built-in model and the mixture dispersions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rhoguide.atmosphere import MarsAtmosphere
from rhoguide.atmosphere.base import TRUTH_GRID, gravity
from rhoguide.atmosphere.mars import THERMAL_LIMITS, thermal_factor
from rhoguide.campaign.dispersions import draw, parse_dispersions, truth_table
from rhoguide.constants import R_GAS_MARS
from rhoguide.errors import ConfigError

H = TRUTH_GRID.values
M_TARGETS = 39  # the LSTM target grid, 4..80 km every 2 km


def test_zero_thermal_change_leaves_the_model_bit_identical() -> None:
    a = MarsAtmosphere(dust=1.0, wave_offset=2.0, seed=3, rpscale=2.0)
    b = MarsAtmosphere(dust=1.0, wave_offset=2.0, seed=3, rpscale=2.0, thermal_offset=0.0,
                       thermal_sd=0.0, thermal_seed=99)
    np.testing.assert_array_equal(a.table().density, b.table().density)


@settings(max_examples=15, deadline=None)
@given(offset=st.floats(-0.4, 0.3), sd=st.floats(0.0, 0.15), seed=st.integers(0, 10**6))
def test_thermal_column_is_hydrostatic_with_the_surface_pressure_kept(
        offset: float, sd: float, seed: int) -> None:
    base = MarsAtmosphere(dust=0.1, wave_offset=1.0, rpscale=0.0).table()
    t = MarsAtmosphere(dust=0.1, wave_offset=1.0, rpscale=0.0, thermal_offset=offset,
                       thermal_sd=sd, thermal_seed=seed).table()
    i0 = int(np.argmin(np.abs(H)))
    assert t.pressure[i0] == pytest.approx(base.pressure[i0], rel=1e-12)
    # ideal gas holds exactly by construction
    np.testing.assert_allclose(t.pressure, t.density * R_GAS_MARS * t.temperature, rtol=1e-12)
    # d ln p / dh = -g / (R T) at the segment midpoints: the trapezoid rule on a 250 m grid
    # with T varying over >= 20 km errs by well under 0.1 %
    dlnp = np.diff(np.log(t.pressure)) / np.diff(H)
    hm = 0.5 * (H[1:] + H[:-1])
    expect = -gravity(hm) / (R_GAS_MARS * 0.5 * (t.temperature[1:] + t.temperature[:-1]))
    np.testing.assert_allclose(dlnp, expect, rtol=2e-3)
    eps = thermal_factor(H, offset, sd, seed)
    assert eps.min() >= THERMAL_LIMITS[0] and eps.max() <= THERMAL_LIMITS[1]


def test_a_colder_column_is_denser_low_and_thinner_high() -> None:
    base = MarsAtmosphere(dust=0.1, wave_offset=1.0, rpscale=0.0)
    cold = MarsAtmosphere(dust=0.1, wave_offset=1.0, rpscale=0.0, thermal_offset=-0.25)
    warm = MarsAtmosphere(dust=0.1, wave_offset=1.0, rpscale=0.0, thermal_offset=0.15)
    h = np.array([0.0, 60e3])
    r_cold = cold.density(h) / base.density(h)
    r_warm = warm.density(h) / base.density(h)
    # at the surface rho ~ p / T with p kept: 1 / 0.75 and 1 / 1.15
    assert r_cold[0] == pytest.approx(1 / 0.75, rel=1e-6)
    assert r_warm[0] == pytest.approx(1 / 1.15, rel=1e-6)
    # aloft the scale height shrinks (grows) with T: e-folds of ~60 km / 10 km x 0.33
    assert r_cold[1] < 0.3 and r_warm[1] > 1.5


def test_thermal_draws_do_not_move_the_paper_draws() -> None:
    paper = parse_dispersions("paper")
    wide = parse_dispersions("uniform:thermal=-0.3..0.15,thermal_sd=0.08")
    for i in range(5):
        a, b = draw(paper, 4, i), draw(wide, 4, i)
        assert (a.dust, a.wave_offset, a.atmosphere_seed, a.noise_seed) == (
            b.dust, b.wave_offset, b.atmosphere_seed, b.noise_seed)
        assert a.thermal_offset == 0.0 and a.thermal_sd == 0.0
        assert -0.3 <= b.thermal_offset <= 0.15 and b.thermal_sd == 0.08


def test_thermal_spec_validation_names_the_field_and_range() -> None:
    with pytest.raises(ConfigError, match="thermal low"):
        parse_dispersions("uniform:thermal=-0.9..0.1")
    with pytest.raises(ConfigError, match="thermal_sd"):
        parse_dispersions("uniform:thermal_sd=0.5")
    assert parse_dispersions(wide := "uniform:dust=0.1..3,wave=1.5..2.5,rpscale=2,"
                             "thermal=-0.3..0.15,thermal_sd=0.08").name == wide


def test_mixture_alternates_components_and_gram_components_count_their_own_profiles(
        tmp_path) -> None:
    gz = tmp_path / "LAT.txt"
    rows = ["HgtMOLA Denkgm3 DENSAV Temp"]  # not a LAT file: only the spec logic is tested
    gz.write_text("\n".join(rows))
    spec = parse_dispersions(f"mix:paper|uniform:thermal=-0.2..0.1|gram:{gz}")
    assert parse_dispersions(spec.name).name == spec.name
    comps = [draw(spec, 7, i) for i in range(7)]
    assert [c.component for c in comps] == [0, 1, 2, 0, 1, 2, 0]
    assert [c.profile_index for c in comps if c.component == 2] == [0, 1]
    assert comps[1].thermal_offset != 0.0 and comps[0].thermal_offset == 0.0
    # a built-in component realises the same atmosphere as its spec alone at that index
    alone = truth_table(draw(parse_dispersions("paper"), 7, 3), parse_dispersions("paper"),
                        0.8, 1.6)
    mixed = truth_table(comps[3], spec, 0.8, 1.6)
    np.testing.assert_array_equal(alone.density, mixed.density)
    with pytest.raises(ConfigError, match="two components"):
        parse_dispersions("mix:paper")
    with pytest.raises(ConfigError, match="empty"):
        parse_dispersions("mix:paper||nominal")


def test_density_bound_of_a_mixed_scale_data_set_is_the_per_case_bound(monkeypatch) -> None:
    """A mixture data set holds cases at several perturbation scales: the evaluation's bound
    must be each case's own, not that of the mean scale. The bound's quadratures are replaced
    by stand-ins worth 10 x the scale they are given (they have tests of their own), so the
    grouping is checked exactly and fast."""
    import rhoguide.learning.evaluate as ev
    from rhoguide.learning.dataset import build_dataset, synthetic_cases
    from rhoguide.learning.model import DensityLSTM

    seen: list[float] = []

    def per_step(rpscale, alt, n_samples, grid=None):  # noqa: ANN001, ANN202
        seen.append(float(rpscale))
        return np.full((*alt.shape, M_TARGETS), 10.0 * float(rpscale))

    def table(rpscale, alt_bins, n_samples):  # noqa: ANN001, ANN202
        return np.full((alt_bins.size, M_TARGETS), 10.0 * float(rpscale))

    monkeypatch.setattr(ev, "_sampled_irreducible", per_step)
    monkeypatch.setattr(ev, "_irreducible_table", table)
    cases = synthetic_cases(n_case=4, n_step=8, seed=3)
    cases["rpscale"] = ("case", np.array([2.0, 2.0, 1.0, 1.0]))
    ds = build_dataset(cases)
    assert "rpscale" in ds
    out = ev.evaluate_density(DensityLSTM(hidden=4, layers=1), ds, bayes=False)
    assert sorted(seen) == [1.0, 2.0]  # one quadrature per scale, not one at the mean 1.5
    # half the cases at 20 %, half at 10 %: the case mean (a linear stand-in cannot tell
    # this from the mean scale; the quadrature calls above can), and per step the two groups
    # stay apart
    np.testing.assert_allclose(out.irreducible_pct, 15.0)
    assert set(np.round(np.unique(out.irreducible_step_pct[np.isfinite(
        out.irreducible_step_pct)]), 6)) <= {10.0, 15.0, 20.0}
