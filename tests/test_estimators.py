"""Classical estimators: exponential, fading-memory, oracle and ideal, behind one interface."""

from __future__ import annotations

import numpy as np
import pytest

from rhoguide.atmosphere import ONBOARD_GRID, ExponentialAtmosphere, MarsAtmosphere
from rhoguide.atmosphere import conditional_density as cond
from rhoguide.constants import DEG, R_MARS
from rhoguide.errors import ConfigError
from rhoguide.estimators import EstimatorContext, make_estimator
from rhoguide.simulation import measure
from rhoguide.vehicle import Vehicle

G = ONBOARD_GRID.values


def _tables(n: int = 3):
    return [MarsAtmosphere(dust=0.3 + 0.8 * i, wave_offset=1.6 + 0.3 * i, seed=11 + i,
                           rpscale=2.0, latitude=46 * DEG).table() for i in range(n)]


def test_registry_names_and_errors() -> None:
    from rhoguide.estimators import available

    assert {"exponential", "fading-memory", "oracle", "ideal", "lstm"} <= set(available())
    with pytest.raises(ConfigError, match="allowed"):
        make_estimator("kalman")


def test_exponential_hands_the_paper_model_to_every_case() -> None:
    est = make_estimator("exponential")
    est.reset(4, EstimatorContext(Vehicle()))
    od = est.density()
    assert od.log_density.shape == (4, ONBOARD_GRID.count)
    # exact: the row is log(2.63e-2) - h / 10.15 km evaluated on the grid
    np.testing.assert_allclose(od.log_density[2], np.log(2.63e-2) - G / 10.15e3, rtol=1e-12)
    assert np.all(od.lift_scale == 1) and np.all(od.drag_scale == 1)


def test_oracle_sees_the_whole_truth_and_needs_it() -> None:
    tabs = _tables()
    est = make_estimator("oracle")
    with pytest.raises(ValueError):
        est.reset(3, EstimatorContext(Vehicle(), None))
    est.reset(3, EstimatorContext(Vehicle(), tabs))
    np.testing.assert_allclose(est.density().log_density[1], tabs[1].log_density(G), rtol=0,
                               atol=1e-12)


def test_fading_memory_converges_to_the_true_density_ratio() -> None:
    """Truth = 1.7 x the exponential model: the filtered drag and lift ratios must approach
    1.7 geometrically, (1 - beta)-weighted: after n updates the error is 0.7 beta^n."""
    veh = Vehicle()
    scale = 1.7
    truth = ExponentialAtmosphere(rho0=2.63e-2 * scale).table()
    est = make_estimator("fading-memory", beta=0.9)
    est.reset(1, EstimatorContext(veh))
    from rhoguide.mission import Mission

    x = Mission().entry_cartesian()[None, :].copy()
    x[0, :3] *= (R_MARS + 40e3) / np.linalg.norm(x[0, :3])  # put the vehicle at 40 km
    lr = np.log(truth.density)[None, :]
    lp = np.log(truth.pressure)[None, :]
    a = truth.sound_speed[None, :]
    n = 60
    for _ in range(n):
        m = measure(x, np.array([0.4]), lr, lp, a, truth.grid.start, truth.grid.step, veh)
        est.update(m, np.array([True]))
    od = est.density()
    expected_err = (scale - 1.0) * 0.9**n  # 1.3e-3
    # the model density is interpolated log-linearly on a 250 m grid: exact for an exponential
    assert abs(od.drag_scale[0] - scale) <= expected_err + 1e-9
    assert abs(od.lift_scale[0] - scale) <= expected_err + 1e-9


def test_fading_memory_ignores_inactive_rows_and_low_load() -> None:
    est = make_estimator("fading-memory")
    est.reset(2, EstimatorContext(Vehicle()))
    m = np.zeros((2, 10))
    m[:, 0] = R_MARS + 120e3
    m[:, 3] = 4000.0
    m[:, 6:9] = [0.01, 0.0, 0.0]  # below the 0.15 g activation load
    est.update(m, np.array([True, False]))
    assert np.all(est.density().drag_scale == 1.0)


def test_ideal_is_the_truth_above_the_vehicle_and_the_conditional_expectation_below() -> None:
    tabs = _tables()
    est = make_estimator("ideal")
    est.reset(3, EstimatorContext(Vehicle(), tabs))
    m = np.zeros((3, 10))
    hv = np.array([55e3, 30.3e3, 80.1e3])
    m[:, 0] = R_MARS + hv
    est.update(m, np.ones(3, bool))
    rows = est.density().log_density
    for i, t in enumerate(tabs):
        above = G >= hv[i]
        np.testing.assert_allclose(rows[i, above], t.log_density(G[above]), atol=1e-12)
        # the batched path computes exactly what the per-case function does (same grid nodes)
        np.testing.assert_allclose(rows[i], np.log(cond(t, hv[i], G)), atol=1e-12)
    # flying lower only ever adds knowledge: a row changes only when the vehicle descends
    m[:, 0] = R_MARS + hv + 5e3
    est.update(m, np.ones(3, bool))
    np.testing.assert_allclose(est.density().log_density, rows, atol=0)


def test_ideal_falls_back_to_the_per_case_function_without_perturbation() -> None:
    from rhoguide.atmosphere import AtmosphereTable

    t = _tables(1)[0]
    plain = AtmosphereTable(t.grid, t.density, t.pressure, t.temperature, t.sound_speed,
                            mean_density=t.mean_density)
    est = make_estimator("ideal")
    est.reset(1, EstimatorContext(Vehicle(), [plain]))
    m = np.zeros((1, 10))
    m[0, 0] = R_MARS + 50e3
    est.update(m, np.ones(1, bool))
    np.testing.assert_allclose(est.density().log_density[0], np.log(cond(plain, 50e3, G)),
                               atol=1e-12)


def test_the_shipped_lstm_flies_without_training() -> None:
    """The pretrained quick-preset model ships with the package (rhoguide/data)."""
    from rhoguide.guidance.fnpeg import GuidanceConfig
    from rhoguide.mission import Mission
    from rhoguide.simulation import simulate

    tabs = _tables(3)
    res = simulate(Mission(), Vehicle(), GuidanceConfig(), tabs, make_estimator("lstm"))
    assert np.all(res.status == 0)
    # the quick model's in-loop mean miss is ~0.5 km with p99 ~1.5 km (reproduce --preset
    # quick); 2 km is the paper's acceptance circle
    assert np.all(res.miss < 2e3), res.miss
