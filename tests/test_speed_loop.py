"""The closed loop's fast paths (issue 14) against the code they replace.

- ``dynamics.measure.measure_rows`` (one numba pass) against the NumPy formulas of
  ``frames.cartesian_to_spherical``, ``eom.sensed_acceleration`` and
  ``shock.stagnation_pressure``;
- the noise drawn in one block per case against the per-step ``NoiseModel.apply`` draws;
- per-case truth vehicles in one ``propagate`` call against one call per case.
"""

from __future__ import annotations

import numpy as np

from rhoguide.atmosphere import MarsAtmosphere
from rhoguide.constants import R_MARS
from rhoguide.dynamics.eom import RUNNING, HeatingRecord, propagate, sensed_acceleration
from rhoguide.dynamics.measure import measure_rows
from rhoguide.dynamics.shock import stagnation_pressure
from rhoguide.frames import cartesian_to_spherical, spherical_to_cartesian
from rhoguide.mission import Mission
from rhoguide.sensors import N_FEATURES, NoiseModel
from rhoguide.vehicle import Vehicle


def _tables(n: int):
    tabs = [MarsAtmosphere(dust=0.3 + 0.05 * i, seed=i, rpscale=2.0).table() for i in range(n)]
    g = tabs[0].grid
    logrho = np.log(np.stack([t.density for t in tabs]))
    logp = np.log(np.stack([t.pressure for t in tabs]))
    sound = np.stack([t.sound_speed for t in tabs])
    return g, logrho, logp, sound


def _states(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    sph = np.column_stack([R_MARS + rng.uniform(-1e3, 170e3, n), rng.uniform(-3, 3, n),
                           rng.uniform(-1.2, 1.2, n), rng.uniform(200.0, 6000.0, n),
                           rng.uniform(-0.4, 0.1, n), rng.uniform(-3, 3, n)])
    return spherical_to_cartesian(sph)


def _numpy_measure(x, bank, logrho, logp, sound, h0, dh, beta, ld):
    """The measurement rows as the loop computed them before the kernel (NumPy)."""
    sph = cartesian_to_spherical(x)
    h = sph[:, 0] - R_MARS

    def interp(tab):
        u = (h - h0) / dh
        i = np.clip(np.floor(u).astype(np.int64), 0, tab.shape[1] - 2)
        rows = np.arange(tab.shape[0])
        return tab[rows, i] + (u - i) * (tab[rows, i + 1] - tab[rows, i])

    rho, p, a = np.exp(interp(logrho)), np.exp(interp(logp)), interp(sound)
    acc = sensed_acceleration(x, bank, rho, beta, ld)
    p02 = stagnation_pressure(p, sph[:, 3] / a)
    return np.concatenate([sph, acc, np.log10(p02)[:, None]], axis=1)


def test_measure_kernel_matches_the_numpy_formulas():
    n = 40
    g, logrho, logp, sound = _tables(n)
    x = _states(n)
    bank = np.random.default_rng(1).uniform(-3, 3, n)
    v = Vehicle()
    want = _numpy_measure(x, bank, logrho, logp, sound, g.start, g.step,
                          v.ballistic_coefficient, v.lift_to_drag)
    got = np.full((n, N_FEATURES), np.nan)
    rows = np.arange(0, n, 2)  # only these rows are written
    measure_rows(x, bank, rows, logrho, logp, sound, g.start, g.step,
                 v.ballistic_coefficient, v.lift_to_drag, got)
    assert np.isnan(got[1::2]).all()
    # same formulas in the same order; NumPy's vectorised arcsin/arctan2/log10 and libm's
    # scalar ones may differ in the last bit: 4 ulp (9e-16 relative) is that, not a formula
    np.testing.assert_allclose(got[rows], want[rows], rtol=1e-15 * 4, atol=0.0)


def test_measure_kernel_takes_per_case_vehicles():
    n = 12
    g, logrho, logp, sound = _tables(n)
    x = _states(n, seed=3)
    bank = np.full(n, 0.7)
    beta = np.linspace(90.0, 160.0, n)
    ld = np.linspace(0.2, 0.35, n)
    got = np.empty((n, N_FEATURES))
    measure_rows(x, bank, np.arange(n), logrho, logp, sound, g.start, g.step, beta, ld, got)
    want = _numpy_measure(x, bank, logrho, logp, sound, g.start, g.step, beta, ld[:, None])
    # as above: last-bit differences of the vectorised transcendental functions (4 ulp)
    np.testing.assert_allclose(got, want, rtol=1e-15 * 4, atol=0.0)


def test_noise_block_is_the_per_step_draws():
    """simulate draws each case's noise for the whole flight at once: the rows are exactly
    what the per-step NoiseModel.apply draws gave, so noisy campaigns keep their values."""
    noise = NoiseModel()
    meas = np.linspace(1.0, 2.0, N_FEATURES)
    steps = 37
    block = np.random.default_rng(11).standard_normal((steps, N_FEATURES))
    rng = np.random.default_rng(11)
    for k in range(steps):
        np.testing.assert_array_equal(meas + block[k] * noise.sigmas(), noise.apply(meas, rng))


def test_per_case_vehicles_fly_in_one_call_as_one_call_each():
    n = 6
    g, logrho, _, _ = _tables(n)
    m = Mission()
    x0 = np.tile(m.entry_cartesian(), (n, 1))
    beta = np.linspace(100.0, 150.0, n)
    ld = np.linspace(0.22, 0.3, n)
    bank = np.linspace(0.3, 1.2, n)

    def run(idx, b, q):
        x, st = x0[idx].copy(), np.full(len(idx), RUNNING, dtype=np.int64)
        peak, tf = np.zeros(len(idx)), np.zeros(len(idx))
        heat = HeatingRecord.zeros(len(idx), 4.0)
        for k in range(60):
            propagate(x, bank[idx], st, logrho[idx], g.start, g.step, b, q, 0.1, 10,
                      m.final_energy, 0.0, 200e3, peak, float(k), tf, 600.0, heat)
        return x, st, peak, heat.heat_load

    together = run(np.arange(n), beta, ld)
    for i in range(n):
        alone = run(np.array([i]), float(beta[i]), float(ld[i]))
        for a, b in zip(together, alone, strict=True):
            np.testing.assert_array_equal(a[i], b[0])  # the same kernel arithmetic: exact


def test_single_blas_thread_sets_one_and_restores():
    from rhoguide.dynamics.threads import blas_threads, single_blas_thread

    before = blas_threads()  # one count per OpenBLAS loaded (NumPy's wheel has one); empty
    # where NumPy uses another BLAS, and then there is nothing to set
    with single_blas_thread(), single_blas_thread():  # re-entrant
        assert blas_threads() == [1] * len(before)
    assert blas_threads() == before
