"""Tests for rhoguide.atmosphere: grids, tables, exponential and built-in Mars models."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rhoguide.atmosphere import (
    CORRELATION_LENGTH,
    ONBOARD_GRID,
    TRUTH_GRID,
    AltitudeGrid,
    AtmosphereTable,
    ExponentialAtmosphere,
    MarsAtmosphere,
    conditional_density,
    dust_factor,
    gravity,
    ideal_relative_error,
    relative_sigma,
    sampled_conditional_variance,
    sampled_ideal_relative_error,
    split_deviation,
    stack_density,
    wave_factor,
)
from rhoguide.atmosphere.mars import fitted_mean_log_density, inverse_split_deviation
from rhoguide.constants import DEG, G0_MARS, GAMMA_MARS, R_GAS_MARS
from rhoguide.errors import ConfigError

KM = 1e3


def test_grids() -> None:
    assert TRUTH_GRID.values[0] == -2e3 and TRUTH_GRID.stop == 160e3
    assert ONBOARD_GRID.values[0] == 0.0 and ONBOARD_GRID.stop == 160e3
    assert TRUTH_GRID.values.shape == (649,) and ONBOARD_GRID.values.shape == (321,)
    with pytest.raises(ValueError):
        AltitudeGrid(0.0, -1.0, 10)
    with pytest.raises(ValueError):
        AltitudeGrid(0.0, 1.0, 1)


def test_exponential_exact_values() -> None:
    atm = ExponentialAtmosphere()
    h = np.array([0.0, 10.15e3, 50e3])
    s = atm.state(h)
    # Exact closed forms; rtol 1e-14 only allows floating-point rounding.
    np.testing.assert_allclose(s.density, 2.63e-2 * np.exp(-h / 10.15e3), rtol=1e-14)
    assert s.density[1] == pytest.approx(2.63e-2 / math.e, rel=1e-14)
    t = G0_MARS * 10.15e3 / R_GAS_MARS  # isothermal, hydrostatic in uniform g0
    assert t == pytest.approx(199.516, abs=1e-3)
    np.testing.assert_allclose(s.temperature, t, rtol=1e-14)
    np.testing.assert_allclose(s.pressure, s.density * R_GAS_MARS * t, rtol=1e-14)
    np.testing.assert_allclose(s.sound_speed, math.sqrt(GAMMA_MARS * R_GAS_MARS * t), rtol=1e-14)
    # dp/dh = -rho g0 exactly: p = rho0 g0 H exp(-h/H)
    np.testing.assert_allclose(s.pressure, 2.63e-2 * G0_MARS * 10.15e3 * np.exp(-h / 10.15e3))
    assert atm.state(np.zeros((2, 3))).density.shape == (2, 3)
    with pytest.raises(ConfigError, match="scale_height"):
        ExponentialAtmosphere(scale_height=-1.0)


def test_table_interpolation_and_extrapolation() -> None:
    tab = ExponentialAtmosphere().table()
    assert tab.grid == TRUTH_GRID
    h = np.array([[-10e3, -2e3, 3.1e3], [77.77e3, 160e3, 200e3]])
    # An exponential is exactly log-linear, so interpolation and end-slope extrapolation of
    # ln(rho) reproduce it to rounding (rtol 1e-12).
    np.testing.assert_allclose(tab.state(h).density, 2.63e-2 * np.exp(-h / 10.15e3), rtol=1e-12)
    assert tab.state(h).temperature.shape == (2, 3)
    with pytest.raises(ValueError):
        tab.density[0] = 1.0  # read-only arrays
    with pytest.raises(AttributeError):
        tab.rpscale = 2.0  # type: ignore[misc]  # frozen
    on = tab.table(ONBOARD_GRID)
    assert on.grid == ONBOARD_GRID and on.density.shape == (321,)


def test_table_rejects_bad_arrays() -> None:
    with pytest.raises(ValueError, match="shape"):
        AtmosphereTable(TRUTH_GRID, np.ones(3), np.ones(3), np.ones(3), np.ones(3))
    n = TRUTH_GRID.count
    with pytest.raises(ValueError, match="positive"):
        AtmosphereTable(TRUTH_GRID, -np.ones(n), np.ones(n), np.ones(n), np.ones(n))


@pytest.mark.parametrize("dust", [0.1, 2.0])
def test_mean_is_hydrostatic(dust: float) -> None:
    atm = MarsAtmosphere(dust=dust)
    h = np.arange(0.0, 150e3, 250.0)
    dh = 1.0
    s = atm.mean_state(h)
    dpdh = (atm.mean_state(h + dh).pressure - atm.mean_state(h - dh).pressure) / (2 * dh)
    # The mean is integrated exactly for log-linear density between 250 m nodes and interpolated
    # log-linearly, so dp/dh = -rho g holds to the log-linear curvature error (dh/H)^2/8 ~ 1e-4
    # at H ~ 7 km; 2e-3 leaves room for the kinks of the fitted spline.
    np.testing.assert_allclose(dpdh, -s.density * gravity(h), rtol=2e-3)
    np.testing.assert_allclose(s.pressure, s.density * R_GAS_MARS * s.temperature, rtol=1e-12)


def test_determinism_by_seed() -> None:
    a, b, c = (MarsAtmosphere(seed=s).table() for s in (7, 7, 8))
    assert np.array_equal(a.density, b.density) and np.array_equal(a.perturbation, b.perturbation)
    assert not np.array_equal(a.density, c.density)


def test_rpscale_zero_gives_mean() -> None:
    atm = MarsAtmosphere(rpscale=0.0, dust=1.5, wave_offset=2.0, seed=3)
    tab = atm.table()
    np.testing.assert_array_equal(tab.density, tab.mean_density)
    # mean_state interpolates exp(ln rho) at the nodes: equal to rounding (rtol 1e-14)
    np.testing.assert_allclose(tab.density, atm.mean_state(TRUTH_GRID.values).density, rtol=1e-14)


def test_defaults_give_fitted_mean() -> None:
    lat = 46 * DEG
    tab = MarsAtmosphere(rpscale=0.0, latitude=lat).table()
    fit = np.exp(fitted_mean_log_density(TRUTH_GRID.values, lat))
    np.testing.assert_allclose(tab.mean_density, fit, rtol=1e-12)  # rounding only


def test_dust_and_wave_multipliers() -> None:
    h = np.array([0, 10, 30, 40, 50, 60, 70, 80]) * KM
    ratio = [1.06, 0.95, 1.16, 1.63, 2.39, 2.90, 2.2, 2.2]  # docs/design.md s.3
    np.testing.assert_allclose(dust_factor(h, 3.0), ratio, rtol=1e-12)  # PCHIP hits its knots
    np.testing.assert_allclose(dust_factor(h, 0.1), 1.0, rtol=0, atol=0)
    # ln D is linear in tau: halfway in tau gives the geometric mean
    np.testing.assert_allclose(dust_factor(h, 1.55), np.sqrt(ratio), rtol=1e-12)
    assert wave_factor(100 * KM, 2.0) == pytest.approx(2.0)
    assert wave_factor(150 * KM, 2.0) == pytest.approx(2.0)
    assert wave_factor(80 * KM, 2.0) == pytest.approx(1 + math.exp(-1.0))
    np.testing.assert_array_equal(wave_factor(h, 1.0), 1.0)
    mean_d = MarsAtmosphere(dust=3.0, rpscale=0).mean_state(h).density
    mean_0 = MarsAtmosphere(rpscale=0).mean_state(h).density
    np.testing.assert_allclose(mean_d / mean_0, ratio, rtol=1e-12)
    mean_w = MarsAtmosphere(wave_offset=2.5, rpscale=0).mean_state(h)
    np.testing.assert_allclose(mean_w.density / mean_0, wave_factor(h, 2.5), rtol=1e-12)


def test_sigma_and_split_transform() -> None:
    h = np.array([0.0, 100, 130, 200]) * KM
    np.testing.assert_allclose(relative_sigma(h), [0.02, 0.30, 0.45, 0.45])
    assert relative_sigma(70 * KM) == pytest.approx(0.30 * math.exp(-30 / 35))
    s = 0.3
    assert split_deviation(1.0, s, 1.0) == pytest.approx(s)  # high side rho (1 + s)
    assert 1 + split_deviation(-1.0, s, 1.0) == pytest.approx(1 / (1 + s))  # low side rho/(1+s)
    assert 1 + split_deviation(-10.0, s, 2.0) == pytest.approx(0.1)  # clipped
    z = np.linspace(-1.5, 2, 8)  # z = -2 at rpscale 2 would hit the 0.1 clip
    np.testing.assert_allclose(inverse_split_deviation(split_deviation(z, s, 2.0), s, 2.0), z)


def test_the_compiled_split_rule_is_the_array_rule() -> None:
    """``split_deviation_scalar`` (compiled loops: the ``ideal`` estimator's rows) gives the
    same value as ``split_deviation`` on both branches and both clips, bit for bit: the same
    IEEE operations in the same order."""
    from rhoguide.atmosphere.mars import split_deviation_scalar

    rng = np.random.default_rng(3)
    z = np.concatenate([rng.normal(0.0, 3.0, 400), [0.0, -0.0, 50.0, -50.0]])
    s = rng.uniform(0.02, 0.45, z.size)
    rp = rng.choice([0.0, 0.5, 1.0, 2.0, 3.0], z.size)
    want = np.array([split_deviation(a, b, c) for a, b, c in zip(z, s, rp, strict=True)])
    got = np.array([split_deviation_scalar(a, b, c) for a, b, c in zip(z, s, rp, strict=True)])
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"dust": 0.05}, "dust"),
        ({"dust": 3.5}, "dust"),
        ({"rpscale": 2.5}, "rpscale"),
        ({"rpscale": -0.1}, "rpscale"),
        ({"wave_offset": 3.5}, "wave_offset"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"latitude": 2.0}, "latitude"),
        ({"longitude": 7.0}, "longitude"),
    ],
)
def test_validation(kwargs: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        MarsAtmosphere(**kwargs)


def test_isobaric_perturbation_and_clip() -> None:
    atm = MarsAtmosphere(rpscale=2.0, seed=11)
    tab = atm.table()
    mean = atm.mean_state(TRUTH_GRID.values)
    np.testing.assert_allclose(tab.pressure, mean.pressure, rtol=1e-14)  # node rounding
    np.testing.assert_allclose(tab.pressure, tab.density * R_GAS_MARS * tab.temperature)
    ratio = tab.density / tab.mean_density
    assert ratio.min() >= 0.1 - 1e-12 and ratio.max() <= 10 + 1e-12


def test_conditional_density() -> None:
    tab = MarsAtmosphere(seed=5, rpscale=2.0).table()
    h = TRUTH_GRID.values
    hv = 40 * KM
    pred = conditional_density(tab, hv, h)
    above = h >= hv
    # exact truth above (the table's own ln-interpolation at its nodes: rounding, rtol 1e-14)
    np.testing.assert_allclose(pred[above], tab.density[above], rtol=1e-14)
    # far below (> 10 L) the prediction is the mean (z decayed by e^-10 ~ 5e-5, s ~ 2 %)
    far = h < hv - 81 * KM
    np.testing.assert_allclose(pred[far], tab.mean_density[far], rtol=1e-5)
    # just below, continuous with the truth at the vehicle (z interpolation vs ln rho: 1e-3)
    assert conditional_density(tab, hv, hv - 1.0) == pytest.approx(tab.density_at(hv), rel=1e-3)
    # vectorised over vehicle altitude and targets
    out = conditional_density(tab, np.array([[30e3], [60e3]]), np.array([10e3, 20e3, 70e3]))
    assert out.shape == (2, 3)
    # fallbacks: no perturbation (decay the log-deviation), no mean (hold ratio to exponential)
    bare = AtmosphereTable(
        tab.grid, tab.density, tab.pressure, tab.temperature, tab.sound_speed,
        mean_density=tab.mean_density,
    )
    p2 = conditional_density(bare, hv, h)
    np.testing.assert_allclose(p2[above], tab.density[above], rtol=1e-14)
    np.testing.assert_allclose(p2[far], tab.mean_density[far], rtol=1e-4)
    none = AtmosphereTable(tab.grid, tab.density, tab.pressure, tab.temperature, tab.sound_speed)
    p3 = conditional_density(none, hv, h)
    k = tab.density_at(hv) / (2.63e-2 * np.exp(-hv / 10.15e3))
    np.testing.assert_allclose(p3[~above], k * 2.63e-2 * np.exp(-h[~above] / 10.15e3))


def test_ideal_relative_error() -> None:
    hv = 60 * KM
    targets = np.array([70, 60, 59, 50, 30, 5]) * KM
    err = ideal_relative_error(targets, hv, rpscale=2.0, n_samples=20_000, seed=0)
    assert err.shape == targets.shape
    assert err[0] == 0.0 and err[1] == 0.0
    # for one target, the error grows as the vehicle is further above it (same draws)
    grow = ideal_relative_error(30 * KM, np.array([31, 35, 45, 80]) * KM, rpscale=2.0)
    assert np.all(np.diff(grow) > 0)
    # Far below, z is independent of z(h_v): the error is the unconditional E|x|/(1+x) with
    # s = 0.02 at 5 km, about 2 * 0.8 * 0.02 ~ 3 %; the MC with 2e4 draws is good to ~1 %.
    assert 2.0 < err[-1] < 4.5
    same = ideal_relative_error(targets, hv, rpscale=2.0, n_samples=20_000, seed=0)
    np.testing.assert_array_equal(err, same)


def test_sampled_conditional_variance_is_the_ou_bridge() -> None:
    L = CORRELATION_LENGTH
    h = np.array([50.0, 60.0, 70.0]) * KM
    # samples 70.75, 69.25 km: 70 km sits mid-way, gap 2d = 1.5 km -> tanh(d / L) (exact)
    s = np.array([[90.0, 70.75, 69.25, 60.0]]) * KM
    v = sampled_conditional_variance(h, s)
    assert v.shape == (1, 4, 3)
    assert v[0, 0, 2] == pytest.approx(-np.expm1(-2 * 20 * KM / L), rel=1e-12)  # only above
    assert v[0, 1, 2] == pytest.approx(-np.expm1(-2 * 0.75 * KM / L), rel=1e-12)
    assert v[0, 2, 2] == pytest.approx(np.tanh(0.75 * KM / L), rel=1e-12)
    assert v[0, 3, 1] == 0.0  # sampled exactly
    # nothing sampled yet (NaN step) is the prior; a sample below only (rising vehicle)
    w = sampled_conditional_variance(h, np.array([np.nan, 40.0 * KM]))
    assert w[0].tolist() == [1.0, 1.0, 1.0]
    assert w[1, 0] == pytest.approx(-np.expm1(-2 * 10 * KM / L), rel=1e-12)


def test_grid_conditional_variance_is_that_of_the_interpolated_chain() -> None:
    """``grid=``: z on grid nodes, linear in between (how truth tables are realised).

    A 5 m grid is the continuous process (the bridge to 1e-6); on TRUTH_GRID two samples in one
    250 m cell pin the target exactly; off-node samples match a regression on 20000 realised,
    interpolated chains (the MC variance of a variance estimate at n = 2e4 is ~1 %; 5 % is
    5 sigma).
    """
    from rhoguide.atmosphere.mars import gauss_markov

    targets = np.array([10.0, 30.1, 60.3, 70.77]) * KM
    s = np.array([[80.0, 71.53, 70.12, 61.0, 59.9, 31.0, 29.5, 10.1, 9.95]]) * KM
    fine = AltitudeGrid(-2e3, 5.0, 40_000)
    np.testing.assert_allclose(sampled_conditional_variance(targets, s, grid=fine),
                               sampled_conditional_variance(targets, s), rtol=0, atol=1e-6)
    v = sampled_conditional_variance(targets, s, grid=TRUTH_GRID)
    cont = sampled_conditional_variance(targets, s)
    assert (v[0, -1] <= cont[0, -1]).all() and v[0, -1, 3] < 0.92 * cont[0, -1, 3]
    same_cell = sampled_conditional_variance(
        np.array([20.1 * KM]), np.array([[20.2 * KM, 20.05 * KM]]), grid=TRUTH_GRID)
    assert same_cell[0, -1, 0] == pytest.approx(0.0, abs=1e-9)
    rng = np.random.default_rng(1)
    pts = np.array([71.53, 70.12, 70.77]) * KM
    x = np.array([np.interp(pts, TRUTH_GRID.values, gauss_markov(TRUTH_GRID, CORRELATION_LENGTH,
                                                                  rng)) for _ in range(20_000)])
    coef = np.linalg.lstsq(x[:, :2], x[:, 2], rcond=None)[0]
    realised = np.var(x[:, 2] - x[:, :2] @ coef)
    assert realised == pytest.approx(v[0, 2, 3], rel=0.05)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.0, 130e3), min_size=1, max_size=30))
def test_more_samples_never_add_variance(samples) -> None:
    """Information only accumulates: v after step i+1 <= v after step i, and 0 <= v <= 1."""
    v = sampled_conditional_variance(np.arange(4, 81, 2) * KM, np.array(samples))
    assert ((v >= 0) & (v <= 1)).all()
    # 1e-12: the bridge's sinh ratio for gaps of ~10 L rounds at a few 1e-15 (measured 1.9e-15
    # when a new sample 1e-7 m from an old one replaces it)
    assert (np.diff(v, axis=0) <= 1e-12).all()


def test_sampled_ideal_error_matches_realised_bridge_estimates() -> None:
    """The bound equals the error of the bridge conditional median on real model draws.

    Samples at 250 m grid nodes 0.75 km either side of each target (so the truth's z is the
    grid's Gauss-Markov chain exactly); 300 atmospheres at perturbation scale 2. The realised
    mean absolute error has a Monte Carlo standard error of ~4 % of itself at n = 300 (the
    absolute error's spread is about its mean), hence the 12 % (3 sigma) tolerance.
    """
    L = CORRELATION_LENGTH
    targets = np.array([60.0, 66.0, 72.0, 78.0]) * KM
    d = 0.75 * KM
    errs = []
    for seed in range(300):
        tab = MarsAtmosphere(seed=seed, rpscale=2.0, dust=0.5).table()
        z = tab._lerp(tab.perturbation, np.concatenate([targets + d, targets - d]), clamp=True)
        za, zb = z[:4], z[4:]
        a = b = d / L
        zhat = (za * np.sinh(b) + zb * np.sinh(a)) / np.sinh(a + b)
        sig = tab._lerp(tab.relative_sigma, targets, clamp=True)
        mean = np.exp(np.interp(targets, tab.altitude, np.log(tab.mean_density)))
        pred = mean * (1.0 + split_deviation(zhat, sig, 2.0))
        errs.append(np.abs(pred / tab.density_at(targets) - 1.0) * 100.0)
    realised = np.mean(errs, axis=0)
    samples = np.stack([targets + d, targets - d], axis=-1)  # per target: one pass, 2 samples
    bound = np.array([
        sampled_ideal_relative_error(targets, s, rpscale=2.0)[-1, k] for k, s in enumerate(samples)
    ])
    np.testing.assert_allclose(realised, bound, rtol=0.12)
    assert (bound > 2.0).all()  # the paper's "<= 1 %" behind the vehicle is out of reach


def test_stack_density() -> None:
    tables = [MarsAtmosphere(seed=s).table() for s in range(4)] + [ExponentialAtmosphere().table()]
    assert stack_density(tables).shape == (5, TRUTH_GRID.count)
    with pytest.raises(ValueError, match="is on"):
        stack_density([tables[0], tables[0].table(ONBOARD_GRID)])


@settings(max_examples=40, deadline=None)
@given(
    dust=st.floats(0.1, 3.0),
    wave=st.floats(0.0, 3.0),
    seed=st.integers(0, 2**63),
    rpscale=st.floats(0.0, 2.0),
    lat=st.floats(-math.pi / 2, math.pi / 2),
)
def test_density_positive_and_finite(
    dust: float, wave: float, seed: int, rpscale: float, lat: float
) -> None:
    atm = MarsAtmosphere(dust=dust, wave_offset=wave, seed=seed, rpscale=rpscale, latitude=lat)
    tab = atm.table()
    for a in (tab.density, tab.pressure, tab.temperature, tab.sound_speed, tab.mean_density):
        assert np.all(np.isfinite(a)) and np.all(a > 0)
    ratio = tab.density / tab.mean_density
    assert np.all((ratio >= 0.1 - 1e-12) & (ratio <= 10 + 1e-12))
    h = np.linspace(-10e3, 200e3, 50)
    assert np.all(np.isfinite(atm.density(h))) and np.all(atm.density(h) > 0)


def test_density_reference_is_the_metric_minimiser():
    """The known-parameter reference predicts the 1/rho-weighted conditional median, which
    minimises E|rho_hat/rho - 1|: no constructed estimator beats it beyond sampling error."""
    from rhoguide.atmosphere.conditional import optimal_ratio
    from rhoguide.atmosphere.mars import split_deviation

    rng = np.random.default_rng(3)
    # s(h) <= 0.17 on the 4-80 km targets of the density evaluation; u from a sample close
    # above to no information at all
    for u, s in ((0.3, 0.05), (0.7, 0.1), (1.0, 0.17)):
        # brute force: the weighted median of 2M draws of the ratio at fixed m; the
        # quadrature must agree within 0.2 % (the sorted-sample weighted median's own error
        # reaches ~0.1 % in the low tail, where the 1/rho weights are largest)
        for m in (-1.5, 0.0, 1.0):
            t = np.sort(1.0 + split_deviation(m + u * rng.standard_normal(2_000_000), s, 2.0))
            c = np.cumsum(1.0 / t)
            exact = t[np.searchsorted(c, 0.5 * c[-1])]
            assert optimal_ratio(np.array([m]), u, s, 2.0)[0] == pytest.approx(exact, rel=2e-3)
        # the mean error over cases (m ~ N(0, 1 - u^2)): scaling the reference by (1 + d) or
        # replacing it by the plain conditional median never helps beyond 3 standard errors
        z0, e = rng.standard_normal(200_000), rng.standard_normal(200_000)
        m = np.sqrt(1.0 - u * u) * z0
        true = 1.0 + split_deviation(m + u * e, s, 2.0)
        best = optimal_ratio(m, u, s, 2.0)

        def err(pred, true=true):
            return np.abs(pred - true) / true

        base = err(best)
        for rival in (best * 0.98, best * 1.02, 1.0 + split_deviation(m, s, 2.0)):
            d = err(rival) - base
            assert d.mean() > -3.0 * d.std() / np.sqrt(d.size)


def test_gauss_markov_kernel_is_the_plain_recursion() -> None:
    """The numba recursion of ``gauss_markov`` gives the same bits as the plain Python loop it
    replaced (every stored campaign's truth depends on it): exact equality on 50 seeds."""
    import math

    from rhoguide.atmosphere.mars import CORRELATION_LENGTH, TRUTH_GRID, gauss_markov

    a = math.exp(-TRUTH_GRID.step / CORRELATION_LENGTH)
    b = math.sqrt(1.0 - a * a)
    for seed in range(50):
        e = np.random.default_rng(seed).standard_normal(TRUTH_GRID.count)
        z = np.empty(TRUTH_GRID.count)
        z[-1] = e[-1]
        for i in range(TRUTH_GRID.count - 2, -1, -1):
            z[i] = a * z[i + 1] + b * e[i]
        got = gauss_markov(TRUTH_GRID, CORRELATION_LENGTH, np.random.default_rng(seed))
        assert np.array_equal(got, z)
