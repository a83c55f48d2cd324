"""FNPEG: predictor accuracy and monotonicity, corrector convergence and saturation, lateral
logic, closed-loop accuracy with the oracle and the classical estimators, trim."""

from __future__ import annotations

import numpy as np
import pytest

from rhoguide.atmosphere.base import ONBOARD_GRID
from rhoguide.campaign.dispersions import DispersionSpec, draw, truth_table
from rhoguide.campaign.truth import nominal_truth, truth_site
from rhoguide.constants import DEG, OMEGA_MARS, R_MARS, TIME_SCALE, VELOCITY_SCALE
from rhoguide.dynamics import energy
from rhoguide.estimators.base import OnboardDensity
from rhoguide.estimators.classical import (
    ExponentialEstimator,
    FadingMemoryEstimator,
    OracleEstimator,
)
from rhoguide.frames import great_circle
from rhoguide.guidance._predictor import predict_planar, predict_rotating, solve_batch
from rhoguide.guidance.fnpeg import FNPEG, GuidanceConfig
from rhoguide.mission import Mission
from rhoguide.simulation import Status, simulate
from rhoguide.trim import trim_gamma0
from rhoguide.vehicle import Vehicle

MISSION, VEHICLE, CONFIG = Mission(), Vehicle(), GuidanceConfig()
K_DRAG = R_MARS / (2.0 * VEHICLE.ballistic_coefficient)
W = OMEGA_MARS * TIME_SCALE


@pytest.fixture(scope="module")
def nominal():
    """The nominal truth (paper preset centre) and the oracle's recorded flight through it."""
    truth = nominal_truth("paper")
    res = simulate(MISSION, VEHICLE, CONFIG, [truth], OracleEstimator(), record=True)
    return truth, res


@pytest.fixture(scope="module")
def start_state(nominal):
    """Navigation state at guidance start (measured: t = 62 s, 65.4 km, 4043 m/s,
    gamma -14.3 deg), and the oracle's onboard log-density row."""
    truth, res = nominal
    k = int(res.guidance_start[0])
    assert k > 0
    row = np.ascontiguousarray(truth.log_density(ONBOARD_GRID.values))
    return res.nav[0, k].copy(), res.nav[0, k + 30].copy(), row


def _energy(nav) -> float:
    return R_MARS / nav[0] - 0.5 * (nav[3] / VELOCITY_SCALE) ** 2


def _range(nav) -> float:
    s, _ = great_circle(nav[1], nav[2], MISSION.target_longitude, MISSION.target_latitude)
    return float(s)


def planar(sig0, nav, row, de=CONFIG.energy_step) -> float:
    return predict_planar(sig0, nav[0] / R_MARS, nav[4], _range(nav), _energy(nav),
                          MISSION.final_energy, CONFIG.sigma_final, row, ONBOARD_GRID.start,
                          ONBOARD_GRID.step, 1.0, 1.0, VEHICLE.lift_to_drag, K_DRAG, R_MARS,
                          de, CONFIG.ceiling)


def _y0(nav) -> np.ndarray:
    return np.array([nav[0] / R_MARS, nav[1], nav[2], nav[3] / VELOCITY_SCALE, nav[4], nav[5]])


def rotating(sig0, nav, row, sign=1.0, de=CONFIG.energy_step) -> float:
    return predict_rotating(sig0, sign, _y0(nav), _energy(nav), MISSION.final_energy,
                            CONFIG.sigma_final, row, ONBOARD_GRID.start, ONBOARD_GRID.step,
                            1.0, 1.0, VEHICLE.lift_to_drag, K_DRAG, R_MARS, W,
                            MISSION.target_longitude, MISSION.target_latitude, de,
                            CONFIG.ceiling)


def solve(navs, rows, guesses, model=0, stop_rule=0, tol=1e-6):
    """solve_batch over len(navs) cases; returns (sigma0, z, predictions, flag)."""
    navs = np.atleast_2d(np.asarray(navs, float))
    n = navs.shape[0]
    e = np.array([_energy(v) for v in navs])
    s = np.array([_range(v) for v in navs])
    y0 = np.stack([_y0(v) for v in navs])
    out_sig, out_z = np.zeros(n), np.zeros(n)
    npred, flag = np.zeros(n, np.int64), np.zeros(n, np.int64)
    solve_batch(np.arange(n, dtype=np.int64), np.asarray(guesses, float), np.ones(n), y0, s, e,
                MISSION.final_energy, CONFIG.sigma_final, np.ascontiguousarray(rows),
                ONBOARD_GRID.start, ONBOARD_GRID.step, np.ones(n), np.ones(n),
                VEHICLE.lift_to_drag, K_DRAG, R_MARS, W, MISSION.target_longitude,
                MISSION.target_latitude, CONFIG.energy_step, CONFIG.ceiling, model, stop_rule,
                tol, CONFIG.max_iterations, CONFIG.fd_step, out_sig, out_z, npred, flag)
    return out_sig, out_z, npred, flag


# --------------------------------------------------------------------------------- predictor


@pytest.mark.parametrize("which", [0, 1])
@pytest.mark.parametrize("sigma_deg", [0.0, 45.0, 90.0, 135.0, 180.0])
def test_planar_predictor_energy_step(start_state, which: int, sigma_deg: float) -> None:
    """docs/design.md s.4: energy step 0.005 keeps the predicted range within 10 m of a fine
    (0.0005)
    reference. Measured at guidance start: 2.2 m (sigma0 180) .. 4.6 m (sigma0 0); 30 s
    later below 1 cm. Bound 10 m (docs/design.md s.4)."""
    nav = start_state[which]
    row = start_state[2]
    coarse = planar(sigma_deg * DEG, nav, row, 0.005)
    fine = planar(sigma_deg * DEG, nav, row, 0.0005)
    assert abs(coarse) < 0.05  # a real prediction (not the +-1 skip/ground flags)
    assert abs(coarse - fine) * R_MARS < 10.0


@pytest.mark.parametrize("model", ["planar", "rotating"])
def test_range_to_go_monotone_in_sigma0(start_state, model: str) -> None:
    """More bank -> less vertical lift -> shorter flight -> more range left at ef: z grows
    strictly with sigma0 over 0..180 deg (5 deg grid) at guidance start. Measured (planar):
    z from -14.8 km (full lift up) to +12.7 km (full lift down), smallest increment 331 m."""
    nav, _, row = start_state
    f = planar if model == "planar" else rotating
    z = np.array([f(s * DEG, nav, row) for s in range(0, 181, 5)]) * R_MARS
    assert np.all(np.diff(z) > 0.0)
    assert z[0] < -5e3 and z[-1] > 5e3  # the solution (z = 0) is well inside the range


def test_solve_batch_converges(start_state) -> None:
    """Newton/secant reaches |z| <= 1e-6 rad (3.4 m) from any guess, both predictors, at
    guidance start and 30 s later. Measured: 3-7 predictions; planar sigma0 = 89.96 deg at
    guidance start (the trim aims for 90), rotating 103.98 deg."""
    nav0, nav30, row = start_state
    guesses = np.array([0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 180.0]) * DEG
    for model, predict in ((0, planar), (1, rotating)):
        for nav in (nav0, nav30):
            sig, z, npred, flag = solve([nav] * 7, np.tile(row, (7, 1)), guesses, model=model)
            assert np.all(flag == 0), flag
            assert np.all(np.abs(z) <= 1e-6), z
            assert np.all(npred <= 10), npred
            # the returned z is the prediction at the returned sigma0 (no stale value)
            for s_, z_ in zip(sig, z, strict=True):
                assert predict(s_, nav, row) == z_
            # unique root: all guesses agree to the root's width |z| / |dz/dsigma|
            # (331 m per 5 deg -> 3.4 m ~ 0.05 deg)
            assert np.ptp(sig) < 0.1 * DEG
    sig, *_ = solve([nav0], row[None], [90 * DEG])
    assert sig[0] == pytest.approx(90 * DEG, abs=0.5 * DEG)  # the trim's target


@pytest.mark.parametrize("model", [0, 1])
@pytest.mark.parametrize(
    ("factor", "bound"),
    [(5.0, 0.0), (0.7, np.pi)],
    ids=["onboard-5x-denser->lift-up", "onboard-0.7x->lift-down"],
)
def test_saturation_is_accepted_at_once(start_state, model, factor, bound) -> None:
    """An onboard atmosphere much denser than the one the state was flown in predicts an
    undershoot even at full lift up: sigma0 = 0 with flag 2 (saturated); 30 % thinner, an
    overshoot even at full lift down: sigma0 = 180 deg, flag 2. Measured 2-4 predictions
    from guesses 0/90/180 deg (docs/design.md s.4: without the bound handling ~14 per call)."""
    nav, _, row = start_state
    guesses = np.array([0.0, 90.0, 180.0]) * DEG
    sig, z, npred, flag = solve([nav] * 3, np.tile(row + np.log(factor), (3, 1)), guesses,
                                model=model)
    assert np.all(flag == 2), flag
    assert np.all(sig == bound)
    assert np.all(npred <= 4), npred
    assert np.all(np.sign(z) == (1.0 if bound == 0.0 else -1.0))


def test_exponential_model_saturates(start_state) -> None:
    """The paper's exponential model is 4-20x the truth at 60-100 km (docs/design.md s.3): at
    guidance start it demands full lift up, accepted at once."""
    nav, _, _ = start_state
    est = ExponentialEstimator()
    est.reset(1, None)  # the exponential model reads no context
    exp_row = est.density().log_density
    sig, z, npred, flag = solve([nav], exp_row, [90 * DEG])
    assert flag[0] == 2 and sig[0] == 0.0 and npred[0] <= 4 and z[0] > 0


# ----------------------------------------------------------------------------- lateral logic


def test_deadband_linear_in_speed() -> None:
    """Paper Table 6: 2.0 deg at entry speed, 1.5 deg at the target speed, linear between."""
    g = FNPEG(MISSION, VEHICLE)
    v0, vf = MISSION.entry_speed, MISSION.target_speed
    assert g.deadband(np.array(v0)) == pytest.approx(2.0 * DEG, rel=1e-12)
    assert g.deadband(np.array(vf)) == pytest.approx(1.5 * DEG, rel=1e-12)
    assert g.deadband(np.array(0.5 * (v0 + vf))) == pytest.approx(1.75 * DEG, rel=1e-12)
    v = np.linspace(vf, v0, 7)
    assert np.allclose(np.diff(g.deadband(v), 2), 0.0, atol=1e-15)


def test_bank_sign_follows_heading_error(start_state) -> None:
    """docs/design.md s.4: outside the deadband sign(sigma) = sign(psi - Psi) (psi right of the
    target azimuth Psi -> turn left -> positive bank); inside it the sign is kept; no
    reversal within reversal_cutoff (10 km) of the target."""
    nav, _, row = start_state
    _, az = great_circle(nav[1], nav[2], MISSION.target_longitude, MISSION.target_latitude)
    od = OnboardDensity(row[None].copy(), np.ones(1), np.ones(1))
    calls = np.array([True])

    def bank_after(dpsi_deg: float, initial: float) -> float:
        g = FNPEG(MISSION, VEHICLE, GuidanceConfig(initial_bank=initial))
        g.reset(1)
        n = nav.copy()
        n[5] = az + dpsi_deg * DEG
        return float(g.command(n[None], od, calls)[0]), int(g.reversals[0])

    b, rev = bank_after(+3.0, -90 * DEG)  # right of the target azimuth: flip to left bank
    assert b > 0 and rev == 1
    b, rev = bank_after(-3.0, 90 * DEG)
    assert b < 0 and rev == 1
    b, rev = bank_after(+1.0, -90 * DEG)  # inside the 2 deg deadband: keep the sign
    assert b < 0 and rev == 0
    # within the cutoff of the target: no reversal however large the error
    g = FNPEG(MISSION, VEHICLE, GuidanceConfig(initial_bank=90 * DEG))
    g.reset(1)
    late = nav.copy()
    late[1], late[2] = MISSION.target_longitude - 0.5e3 / R_MARS, MISSION.target_latitude
    late[5] = -90 * DEG
    g.command(late[None], od, calls)
    assert g.reversals[0] == 0 and g.bank[0] > 0


# --------------------------------------------------------------------------- closed loop


def test_oracle_lands_nominal(nominal) -> None:
    """Perfect density through the nominal built-in atmosphere with the default mission.
    Measured: 0.029 km miss (crossrange 29 m), 79 guidance calls, 2 reversals, first sigma0
    89.96 deg, peak 7.2 g, 141 s. Bound 0.5 km (brief; docs/design.md s.2 prototype: 0.2 km)."""
    _, res = nominal
    assert res.status[0] == Status.LANDED
    assert res.miss[0] < 0.5e3
    # docs/design.md s.2 orders of magnitude: ~70 calls, 2 reversals, ~7.8 g, ~140 s
    assert 40 <= res.guidance_calls[0] <= 120
    assert res.reversals[0] <= 4
    assert 5.0 < res.peak_load_g[0] < 10.0
    assert 100.0 < res.time_of_flight[0] < 200.0
    # the flight ends on the target energy (paper), located within the last RK4 step
    assert energy(res.final_state[0]) == pytest.approx(MISSION.final_energy, abs=1e-9)
    # FNPEG controls range at that energy, not how it splits into altitude and speed:
    # measured 5.9 km at 1229 m/s for the target's 11 km at 1214 m/s (g dh = V dV)
    assert abs(res.final_speed[0] - MISSION.target_speed) < 50.0
    assert abs(res.final_altitude[0] - MISSION.target_altitude) < 6e3


@pytest.fixture(scope="module")
def draws():
    """Paper-dispersion truth tables of seeds 1..20 (case 0), realised where campaigns realise
    them (the track midpoint, 46.10 N 95.52 E; the brief's 46 N 95.5 E rounded)."""
    spec = DispersionSpec.paper()
    site = truth_site(MISSION)
    assert abs(site[0] / DEG - 46.0) < 0.2 and abs(site[1] / DEG - 95.5) < 0.1
    return [truth_table(draw(spec, seed, 0), spec, *site) for seed in range(1, 21)]


@pytest.fixture(scope="module")
def batch_misses(draws):
    out = {}
    for est in (OracleEstimator(), ExponentialEstimator(), FadingMemoryEstimator()):
        res = simulate(MISSION, VEHICLE, CONFIG, draws, est)
        assert np.all(res.status == Status.LANDED), (est.name, res.status)
        out[est.name] = res.miss
    return out


def test_oracle_lands_every_paper_draw(batch_misses) -> None:
    """Paper dispersions, seeds 1..20 (case 0), one batch. Measured: mean 0.111 km, max
    0.204 km. Bound 1 km on every case (brief; docs/design.md s.4 prototype: p99 0.19 km)."""
    miss = batch_misses["oracle"]
    assert miss.shape == (20,)
    assert np.all(miss < 1e3), miss


def test_exponential_misses_by_km_and_fading_memory_does_better(batch_misses) -> None:
    """docs/design.md s.4: the exponential model's bias gives ~10-14 km; the fading-memory filter
    (beta 0.9) corrects much of it. Measured on the same 20 draws: exponential mean 12.3 km
    (10.2 .. 14.9), fading memory mean 1.35 km (0.08 .. 3.97). Asserted: every exponential
    miss in 5..20 km with mean 8..16 km; fading memory better on every draw and its mean
    below half the exponential's."""
    exp_, fm = batch_misses["exponential"], batch_misses["fading-memory"]
    assert np.all((exp_ > 5e3) & (exp_ < 20e3)), exp_
    assert 8e3 < exp_.mean() < 16e3
    assert np.all(fm < exp_)
    assert fm.mean() < 0.5 * exp_.mean()
    assert np.all(batch_misses["oracle"] < fm.mean())


def test_rotation_aware_predictor_lands_oracle(nominal) -> None:
    """GuidanceConfig(rotation=True) with the oracle through the nominal atmosphere.
    Measured: 0.164 km miss (range-to-go -4 m, crossrange 164 m), first sigma0 104 deg.
    Bound 0.5 km (brief)."""
    truth, _ = nominal
    res = simulate(MISSION, VEHICLE, GuidanceConfig(rotation=True), [truth], OracleEstimator())
    assert res.status[0] == Status.LANDED
    assert res.miss[0] < 0.5e3


def test_trim_hits_target_sigma0() -> None:
    """trim_gamma0 on the nominal atmosphere: first sigma0 within 0.5 deg of 90 deg, gamma0 in
    docs/design.md s.2's feasible window -15.5 .. -16.2 deg and equal to the mission default
    (-15.65)
    to the bisection tolerance plus the default's 2-decimal rounding. Measured: -15.6495 deg,
    first sigma0 90.03 deg, nominal miss 30 m, 15 trials."""
    res = trim_gamma0(nominal_truth("paper"))
    assert abs(res.first_sigma0 - 90 * DEG) < 0.5 * DEG
    assert -16.2 < res.gamma0 / DEG < -15.5
    assert res.gamma0 / DEG == pytest.approx(MISSION.entry_flight_path_angle / DEG, abs=0.01)
    assert res.miss < 0.5e3
    # shallower entries need more bank: first sigma0 non-decreasing in gamma0 over the trials
    hist = sorted(res.history)
    sig = [s for _, s, _ in hist]
    assert all(b >= a - 0.5 * DEG for a, b in zip(sig, sig[1:], strict=False))


def test_trim_is_the_same_entry_for_both_lateral_channels() -> None:
    """The entry angle is the mission's: trimmed with a predictive guidance config (other final
    bank, other lateral logic) it is the deadband trim, bit for bit (the trim flies the
    deadband channel whatever it is handed)."""
    truth = nominal_truth("paper")
    a = trim_gamma0(truth, guidance=GuidanceConfig(lateral="deadband"))
    b = trim_gamma0(truth, guidance=GuidanceConfig(lateral="predictive"))
    assert a.gamma0 == b.gamma0 and a.history == b.history
