"""Truth dynamics: invariants, RK4 convergence, aerodynamic geometry, normal-shock P02."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rhoguide.atmosphere import ExponentialAtmosphere, MarsAtmosphere
from rhoguide.constants import DEG, G0_MARS, GAMMA_MARS, MU_MARS, OMEGA_MARS, R_MARS
from rhoguide.dynamics import (
    energy,
    rk4_step,
    sensed_acceleration,
    stagnation_pressure,
    state_derivative,
)
from rhoguide.dynamics.shock import hypersonic_pitot_factor
from rhoguide.frames import cartesian_to_spherical, spherical_to_cartesian
from rhoguide.mission import Mission
from rhoguide.vehicle import Vehicle

VEH = Vehicle()
BETA, LD = VEH.ballistic_coefficient, VEH.lift_to_drag
#: A density-free table: log density -1000 everywhere, exp(-1000) underflows to exactly 0.
VACUUM = np.full(8, -1000.0)


def fly(x, row, h0, dh, duration, dt, sigma=60.0 * DEG, mu=MU_MARS, omega=OMEGA_MARS):
    """Fixed-step RK4 with ``rk4_step`` for round(duration/dt) steps."""
    x = np.asarray(x, float)
    for _ in range(int(round(duration / dt))):
        x = rk4_step(x, sigma, row, h0, dh, BETA, LD, dt, mu=mu, omega=omega)
    return x


def orbit_state() -> tuple[np.ndarray, float]:
    """An inclined ellipse (apoapsis 300 km, 0.95 x circular speed) and its period."""
    r0 = R_MARS + 300e3
    v0 = 0.95 * math.sqrt(MU_MARS / r0)
    x = np.array([r0, 0.0, 0.0, 0.0, v0 * math.cos(0.5), v0 * math.sin(0.5)])
    a = 1.0 / (2.0 / r0 - v0 * v0 / MU_MARS)
    return x, 2.0 * math.pi * math.sqrt(a**3 / MU_MARS)  # ~5934 s


def specific_energy(x: np.ndarray) -> float:
    return 0.5 * float(x[3:] @ x[3:]) - MU_MARS / float(np.linalg.norm(x[:3]))


def jacobi(x: np.ndarray, omega: float) -> float:
    return specific_energy(x) - 0.5 * omega**2 * float(x[0] ** 2 + x[1] ** 2)


# ------------------------------------------------------------------------ vacuum invariants


def test_two_body_energy_conserved_in_vacuum() -> None:
    """omega = 0, no air: V^2/2 - mu/r is a constant of the motion.

    Measured over one period (~5934 s, 593 steps of 10 s): max relative drift 7.5e-11; with
    5 s steps 5.2e-12 (ratio 14.6 ~ 2^4, RK4's energy error). Bound 1e-9: 13x the measured
    value, still ~1e5 x below any physical effect (a 1e-4 relative drag loss per orbit)."""
    x, period = orbit_state()
    e0 = specific_energy(x)
    drift = 0.0
    for _ in range(int(period / 10.0)):
        x = rk4_step(x, 0.3, VACUUM, 0.0, 1e3, BETA, LD, 10.0, mu=MU_MARS, omega=0.0)
        drift = max(drift, abs(specific_energy(x) - e0) / abs(e0))
    assert drift < 1e-9
    # and the orbit stays bound at the right size: r within [periapsis, apoapsis] + 1 m
    assert np.linalg.norm(x[:3]) <= R_MARS + 300e3 + 1.0


@pytest.mark.parametrize("omega", [OMEGA_MARS, 10.0 * OMEGA_MARS])
def test_rotating_frame_jacobi_integral_conserved(omega: float) -> None:
    """With rotation and no air, the Jacobi integral V^2/2 - mu/r - omega^2 (x^2+y^2)/2 is
    conserved while V^2/2 - mu/r alone is not (Coriolis does no work, centrifugal does).

    Measured over one period at 10 s steps: Jacobi drift 3.5e-12 (Mars omega) and 2.1e-10
    (10x omega); the plain energy changes by 8.6e-4 and 19 (relative). Bound 2e-9 on the
    Jacobi integral, and the plain energy must move by more than 1e-4 to show the test
    discriminates."""
    x, period = orbit_state()
    j0, e0 = jacobi(x, omega), specific_energy(x)
    jdrift = edrift = 0.0
    for _ in range(int(period / 10.0)):
        x = rk4_step(x, 0.3, VACUUM, 0.0, 1e3, BETA, LD, 10.0, mu=MU_MARS, omega=omega)
        jdrift = max(jdrift, abs(jacobi(x, omega) - j0) / abs(j0))
        edrift = max(edrift, abs(specific_energy(x) - e0) / abs(e0))
    assert jdrift < 2e-9
    assert edrift > 1e-4


def test_vacuum_derivative_is_gravity_coriolis_centrifugal() -> None:
    """state_derivative (Mars constants) in vacuum equals the analytic rotating-frame terms."""
    x = spherical_to_cartesian(np.array([R_MARS + 80e3, 0.7, 0.6, 3900.0, -0.2, 1.1]))
    out, aero = state_derivative(x, 0.5, VACUUM, 0.0, 1e3, BETA, LD)
    r, v = x[:3], x[3:]
    w = np.array([0.0, 0.0, OMEGA_MARS])
    acc = -MU_MARS * r / np.linalg.norm(r) ** 3 - 2 * np.cross(w, v) - np.cross(w, np.cross(w, r))
    np.testing.assert_array_equal(out[:3], v)
    np.testing.assert_array_equal(aero, 0.0)
    np.testing.assert_allclose(out[3:], acc, rtol=1e-14, atol=1e-14)  # a few ulps of 3.3 m/s^2


def test_energy_is_the_fnpeg_variable() -> None:
    """energy(x) = 1/r~ - V~^2/2 and the mission's final energy is that of its target point."""
    m = Mission()
    x = spherical_to_cartesian(np.array([R_MARS + m.target_altitude, 1.0, 0.8,
                                         m.target_speed, -0.1, 0.3]))
    assert energy(x) == pytest.approx(m.final_energy, rel=1e-14)
    assert energy(m.entry_cartesian()) == pytest.approx(m.entry_energy, rel=1e-14)
    # -(R/mu) x specific energy: same thing in other units
    assert energy(x) == pytest.approx(-R_MARS / MU_MARS * specific_energy(x), rel=1e-13)
    assert G0_MARS * R_MARS == pytest.approx(MU_MARS / R_MARS, rel=1e-15)


# --------------------------------------------------------------------------- RK4 accuracy


def entry_arc_start(table, t_start: float) -> np.ndarray:
    """Reference-mission entry state propagated t_start seconds at 0.1 s, bank 60 deg."""
    row = np.log(table.density)
    return fly(Mission().entry_cartesian(), row, table.grid.start, table.grid.step, t_start, 0.1)


def test_rk4_fourth_order_on_entry_arc() -> None:
    """Convergence order from three step sizes (1, 0.5, 0.25 s) on the 60 s arc from 60 s
    after entry (67 km, 4040 m/s -> 18 km, 2170 m/s: through peak deceleration), with the
    exponential atmosphere as truth, whose log density is linear in altitude so the table
    interpolation is exact and the right-hand side smooth.

    Measured: Richardson order log2(|x1-x.5|/|x.5-x.25|) = 4.05; against a 0.0125 s
    reference 4.05 and 4.04. Asserted within [3.5, 4.5].

    On piecewise-linear log-density tables (TRUTH_GRID, 250 m) the derivative of the
    right-hand side jumps at every node (about four per second of flight), and the error no
    longer scales as dt^4: measured on the nominal Mars table the errors at 1, 0.5, 0.25 s
    are 1.5, 1.0, 1.3 mm (no order at all; everything is tiny), on a dispersed
    rpscale-2 table 2.8 m, 2.6 m, 0.12 m. That is why the 0.1 s accuracy test below is run
    against a dispersed table directly rather than inferred from the order."""
    table = ExponentialAtmosphere().table()
    row, h0, dh = np.log(table.density), table.grid.start, table.grid.step
    x0 = entry_arc_start(table, 60.0)
    sols = [fly(x0, row, h0, dh, 60.0, dt) for dt in (1.0, 0.5, 0.25)]
    d1 = np.linalg.norm(sols[0][:3] - sols[1][:3])
    d2 = np.linalg.norm(sols[1][:3] - sols[2][:3])
    order = math.log2(d1 / d2)
    assert 3.5 <= order <= 4.5, order
    # the arc is a real entry arc: deep in the atmosphere, strongly decelerated
    s0, s1 = cartesian_to_spherical(x0), cartesian_to_spherical(sols[2])
    assert s1[3] < 0.6 * s0[3]
    assert s1[0] - R_MARS < 30e3


@pytest.mark.parametrize("t_start", [40.0, 60.0])
def test_simulation_step_is_submetre(t_start: float) -> None:
    """SimulationSettings.dt = 0.1 s vs dt/8 over a 60 s arc through a dispersed truth table
    (rpscale 2, the paper's perturbation scale: the roughest truth flown).

    Measured final-position differences: 1.5 cm (arc from 40 s: 88 -> 30 km) and 6.1 cm
    (from 60 s: 67 -> 16 km). Bound 1 m (brief): 16x margin, well below guidance relevance."""
    from rhoguide.simulation import SimulationSettings

    dt = SimulationSettings().dt
    assert dt == 0.1
    table = MarsAtmosphere(dust=1.0, wave_offset=2.0, seed=5, rpscale=2.0,
                           latitude=46 * DEG, longitude=95.5 * DEG).table()
    row, h0, dh = np.log(table.density), table.grid.start, table.grid.step
    x0 = entry_arc_start(table, t_start)
    coarse = fly(x0, row, h0, dh, 60.0, dt)
    fine = fly(x0, row, h0, dh, 60.0, dt / 8)
    err = np.linalg.norm(coarse[:3] - fine[:3])
    assert err < 1.0, err
    # sanity: the arc actually decelerates (this is an atmospheric arc, not a coast)
    assert np.linalg.norm(fine[3:]) < 0.9 * np.linalg.norm(x0[3:])


# --------------------------------------------------------------------- aerodynamic forces


@pytest.fixture(scope="module")
def dense_state():
    """A state at 40 km, 3500 m/s, descending 8 deg, heading 70 deg; exponential table."""
    table = ExponentialAtmosphere().table()
    x = spherical_to_cartesian(np.array([R_MARS + 40e3, 1.6, 0.8, 3500.0, -8 * DEG,
                                         70 * DEG]))
    return x, table


@pytest.mark.parametrize("sigma_deg", [0.0, 30.0, 90.0, -60.0, 150.0, 180.0])
def test_lift_drag_geometry(dense_state, sigma_deg: float) -> None:
    """Drag antiparallel to V, lift normal to V, |L|/|D| = L/D; sigma = 0 is lift 'up' in the
    (r, V) plane, sigma = +90 deg is lift along r x V (left of the velocity)."""
    x, table = dense_state
    row = np.log(table.density)
    sig = sigma_deg * DEG
    _, aero = state_derivative(x, sig, row, table.grid.start, table.grid.step, BETA, LD)
    r, v = x[:3], x[3:]
    vhat = v / np.linalg.norm(v)
    drag_vec = (aero @ vhat) * vhat
    lift_vec = aero - drag_vec
    assert aero @ vhat < 0  # drag opposes V
    h = np.linalg.norm(r) - R_MARS
    rho = math.exp(np.interp(h, table.grid.values, row))
    d = rho * (v @ v) / (2 * BETA)
    # 1e-12: the same arithmetic in a different order (numba vs numpy), ~1e3 ulps slack
    assert np.linalg.norm(drag_vec) == pytest.approx(d, rel=1e-12)
    assert abs(lift_vec @ vhat) <= 1e-12 * np.linalg.norm(aero)
    assert np.linalg.norm(lift_vec) / np.linalg.norm(drag_vec) == pytest.approx(LD, rel=1e-12)
    side = np.cross(r, v)
    side /= np.linalg.norm(side)
    up = np.cross(v, side)
    up /= np.linalg.norm(up)
    assert up @ r > 0  # the sigma = 0 direction has a positive radial component
    expected = LD * d * (math.cos(sig) * up + math.sin(sig) * side)
    np.testing.assert_allclose(lift_vec, expected, rtol=0, atol=1e-12 * LD * d)


def test_positive_bank_turns_left(dense_state) -> None:
    """sigma > 0 tilts lift toward r x V: heading (clockwise from north) decreases.

    Over 2 s the heading difference between +90 and -90 deg of bank must match the lateral
    lift term 2 (L/V) t / cos(gamma) to 5 % (the rest of the heading rate - rotation,
    curvature - is common to both and cancels; L and V change by a few % in 2 s)."""
    x, table = dense_state
    row, h0, dh = np.log(table.density), table.grid.start, table.grid.step
    psi = {s: cartesian_to_spherical(fly(x, row, h0, dh, 2.0, 0.1, sigma=s * DEG))[5]
           for s in (90.0, 0.0, -90.0)}
    assert psi[90.0] < psi[0.0] < psi[-90.0]
    _, aero = state_derivative(x, 90 * DEG, row, h0, dh, BETA, LD)
    sph = cartesian_to_spherical(x)
    lift = LD * np.linalg.norm(aero) / math.sqrt(1 + LD**2)
    expected = 2 * lift / sph[3] * 2.0 / math.cos(sph[4])
    assert psi[-90.0] - psi[90.0] == pytest.approx(expected, rel=0.05)


def test_sensed_acceleration_is_the_aero_part(dense_state) -> None:
    """sensed_acceleration = the aerodynamic part of state_derivative = V' minus gravity,
    Coriolis and centrifugal terms; batched over bank angles."""
    x, table = dense_state
    row, h0, dh = np.log(table.density), table.grid.start, table.grid.step
    sig = np.array([-2.0, -0.5, 0.0, 0.7, 1.5, 3.0])
    xs = np.tile(x, (sig.size, 1))
    h = np.linalg.norm(x[:3]) - R_MARS
    rho = np.full(sig.size, math.exp(np.interp(h, table.grid.values, row)))
    sensed = sensed_acceleration(xs, sig, rho, BETA, LD)
    assert sensed.shape == (sig.size, 3)
    r, v = x[:3], x[3:]
    w = np.array([0.0, 0.0, OMEGA_MARS])
    grav_rot = -MU_MARS * r / np.linalg.norm(r) ** 3 - 2 * np.cross(w, v) - np.cross(
        w, np.cross(w, r))
    for k, s in enumerate(sig):
        out, aero = state_derivative(x, s, row, h0, dh, BETA, LD)
        scale = np.linalg.norm(aero)  # ~30 m/s^2 here
        # 1e-12 relative: same formula, numpy vs numba evaluation order
        np.testing.assert_allclose(sensed[k], aero, rtol=0, atol=1e-12 * scale)
        # V' - (gravity + rotation terms): cancellation against |g| ~ 3.5 m/s^2 costs ulps
        np.testing.assert_allclose(out[3:] - grav_rot, aero, rtol=0, atol=1e-12 * scale)


# ------------------------------------------------------------------------------ normal shock


def rayleigh_pitot(p, m, g):
    m2 = m * m
    return p * ((g + 1) ** 2 * m2 / (4 * g * m2 - 2 * (g - 1))) ** (g / (g - 1)) * (
        1 - g + 2 * g * m2) / (g + 1)


@pytest.mark.parametrize("gamma", [GAMMA_MARS, 1.4, 1.2, 1.67])
def test_stagnation_pressure_is_rayleigh_pitot(gamma: float) -> None:
    """The paper's form (P01 times the normal-shock total-pressure ratio) is algebraically the
    Rayleigh pitot formula; 1e-12 relative covers pow() rounding at M up to 40 (the factors
    reach ~1e3^4.6, each power a few ulps, amplified by the exponent g/(g-1) <= 6)."""
    mach = np.concatenate([np.linspace(1.0, 2.0, 11), np.geomspace(2.0, 40.0, 40)])
    p = np.geomspace(1e-2, 1e3, mach.size)
    np.testing.assert_allclose(stagnation_pressure(p, mach, gamma),
                               rayleigh_pitot(p, mach, gamma), rtol=1e-12)


def test_stagnation_pressure_at_and_below_mach_one() -> None:
    """At M = 1 the shock has zero strength: P02 = P01 = P (1 + (g-1)/2)^(g/(g-1)); below
    M = 1 there is no shock and the isentropic P01 is returned; continuous across M = 1."""
    g = GAMMA_MARS
    p01 = 100.0 * (1 + 0.5 * (g - 1)) ** (g / (g - 1))
    assert stagnation_pressure(100.0, 1.0) == pytest.approx(p01, rel=1e-14)
    sub = np.array([0.0, 0.3, 0.9])
    np.testing.assert_allclose(stagnation_pressure(100.0, sub),
                               100.0 * (1 + 0.5 * (g - 1) * sub**2) ** (g / (g - 1)),
                               rtol=1e-14)
    assert stagnation_pressure(100.0, 0.0) == 100.0
    # continuity: the normal-shock loss is third order in (M - 1): dP02/P ~ (M-1)^3
    lo, hi = stagnation_pressure(100.0, 1.0 - 1e-6), stagnation_pressure(100.0, 1.0 + 1e-6)
    assert abs(hi - lo) / p01 < 1e-5


def test_hypersonic_stagnation_pressure_is_094_rho_v2() -> None:
    """Hypersonic limit: with rho V^2 = g p M^2, Rayleigh's formula gives
    P02 / (rho V^2) -> [(g+1)^2 / (4 g)]^(g/(g-1)) * 2/(g+1); for g = 1.28:
    [5.1984 / 5.12]^4.5714 * 2/2.28 = 1.0719 * 0.8772 = 0.9403 (docs/design.md s.3: ~0.94).
    Finite-M corrections are O((g-1)/(g M^2)): +1.6 % at M = 5, < 0.1 % at M = 20;
    so within 2 % for M >= 5."""
    k = hypersonic_pitot_factor(GAMMA_MARS)
    assert k == pytest.approx(0.9403, abs=5e-4)
    # through a real atmosphere: entry conditions of the mission between 80 and 20 km
    atm = MarsAtmosphere(dust=1.55, wave_offset=2.0, seed=1, rpscale=0.0,
                         latitude=46 * DEG, longitude=95.5 * DEG)
    h = np.array([80e3, 60e3, 40e3, 20e3])
    v = np.array([4000.0, 3900.0, 3000.0, 1500.0])
    st = atm.state(h)
    mach = v / st.sound_speed
    assert mach.min() >= 5.0
    ratio = stagnation_pressure(st.pressure, mach) / (st.density * v**2)
    np.testing.assert_allclose(ratio, 0.94, rtol=0.02)
    # and at M = 1e4 the limit itself to 1e-6 (corrections ~ 1e-9)
    pinf = stagnation_pressure(1.0, 1e4)
    assert pinf / (GAMMA_MARS * 1e8) == pytest.approx(k, rel=1e-6)
