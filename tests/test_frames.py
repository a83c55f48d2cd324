"""Frames: spherical <-> Mars-fixed Cartesian conversions and great-circle geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rhoguide.constants import DEG, R_MARS
from rhoguide.frames import (
    cartesian_to_spherical,
    cartesian_velocity,
    great_circle,
    spherical_to_cartesian,
    wrap_angle,
)
from rhoguide.mission import Mission

EPS = np.finfo(float).eps
#: Latitude and flight-path angle are recovered with arcsin, whose condition number is
#: 1/cos(angle); longitude and heading become undefined at |lat| = 90 deg and |gamma| = 90 deg.
#: Valid states are therefore drawn with |lat|, |gamma| <= 85 deg (1/cos = 11.5).
ANGLE_LIMIT = 85.0 * DEG
#: Round-trip tolerance on angles: 64 ulps of rounding in the sin/cos/atan2/arcsin chain,
#: amplified by the arcsin condition number 1/cos(85 deg) ~ 11.5 -> 1.6e-13 rad.
ANGLE_TOL = 64 * EPS / math.cos(ANGLE_LIMIT)
#: Relative tolerance on r and V: sums of squares of O(1)-conditioned components, 16 ulps.
NORM_RTOL = 16 * EPS

sph_states = st.tuples(
    st.floats(R_MARS - 5e3, R_MARS + 400e3),  # r [m]
    st.floats(-math.pi + 1e-6, math.pi - 1e-6),  # lon: away from the atan2 branch cut
    st.floats(-ANGLE_LIMIT, ANGLE_LIMIT),  # lat
    st.floats(1.0, 12e3),  # V [m/s]
    st.floats(-ANGLE_LIMIT, ANGLE_LIMIT),  # gamma
    st.floats(-math.pi + 1e-6, math.pi - 1e-6),  # psi
)


@settings(max_examples=300, deadline=None)
@given(sph_states)
def test_spherical_cartesian_round_trip(state: tuple[float, ...]) -> None:
    sph = np.array(state)
    back = cartesian_to_spherical(spherical_to_cartesian(sph))
    np.testing.assert_allclose(back[[0, 3]], sph[[0, 3]], rtol=NORM_RTOL, atol=0)
    # angles compared modulo 2 pi (lon, psi near +-pi may come back on the other side)
    dang = wrap_angle(back[[1, 2, 4, 5]] - sph[[1, 2, 4, 5]])
    assert np.all(np.abs(dang) <= ANGLE_TOL), dang


cart_component = st.floats(-5e6, 5e6).filter(lambda v: abs(v) > 1.0)


@settings(max_examples=200, deadline=None)
@given(st.tuples(*([cart_component] * 3)), st.tuples(*([st.floats(-8e3, 8e3)] * 3)))
def test_cartesian_spherical_round_trip(pos: tuple, vel: tuple) -> None:
    x = np.array(pos + vel)
    v = np.linalg.norm(x[3:])
    r = np.linalg.norm(x[:3])
    if v < 1.0:
        return
    sph = cartesian_to_spherical(x)
    if abs(sph[2]) > ANGLE_LIMIT or abs(sph[4]) > ANGLE_LIMIT:
        return  # outside the well-conditioned region (see ANGLE_LIMIT)
    back = spherical_to_cartesian(sph)
    # Cartesian errors: angle errors (ANGLE_TOL) times the vector's length, plus rounding.
    assert np.linalg.norm(back[:3] - x[:3]) <= 2 * ANGLE_TOL * r
    assert np.linalg.norm(back[3:] - x[3:]) <= 2 * ANGLE_TOL * v


def test_round_trip_vectorised_over_leading_dims() -> None:
    rng = np.random.default_rng(0)
    sph = np.column_stack([
        R_MARS + rng.uniform(0, 2e5, 24), rng.uniform(-3, 3, 24), rng.uniform(-1.4, 1.4, 24),
        rng.uniform(100, 6e3, 24), rng.uniform(-1.4, 1.4, 24), rng.uniform(-3, 3, 24),
    ]).reshape(2, 3, 4, 6)
    x = spherical_to_cartesian(sph)
    assert x.shape == (2, 3, 4, 6)
    back = cartesian_to_spherical(x)
    assert back.shape == sph.shape
    # |lat|, |gamma| <= 1.4 rad: condition 1/cos(1.4) = 5.9 < 11.5, so ANGLE_TOL applies
    np.testing.assert_allclose(back, sph, rtol=NORM_RTOL, atol=ANGLE_TOL)
    # each row converted alone gives the same numbers (no cross-talk between cases)
    np.testing.assert_array_equal(spherical_to_cartesian(sph[1, 2, 3]), x[1, 2, 3])


@pytest.mark.parametrize(
    ("lon", "lat", "gamma", "psi", "vdir"),
    [
        (0.0, 0.0, 0.0, 90.0, (0, 1, 0)),  # on the prime meridian heading east: +y
        (0.0, 0.0, 0.0, 0.0, (0, 0, 1)),  # heading north: +z
        (0.0, 0.0, 90.0, 0.0, (1, 0, 0)),  # straight up: radial
        (90.0, 0.0, 0.0, 90.0, (-1, 0, 0)),  # at 90 E heading east: -x
        (0.0, 0.0, -30.0, 180.0, (-0.5, 0, -math.sqrt(3) / 2)),  # descending southward
    ],
)
def test_known_velocity_directions(lon, lat, gamma, psi, vdir) -> None:
    """Heading clockwise from north, gamma above the local horizon (frames docstring)."""
    x = spherical_to_cartesian(np.array([R_MARS, lon * DEG, lat * DEG, 2.0, gamma * DEG,
                                         psi * DEG]))
    up = np.array([math.cos(lat * DEG) * math.cos(lon * DEG),
                   math.cos(lat * DEG) * math.sin(lon * DEG), math.sin(lat * DEG)])
    np.testing.assert_allclose(x[:3], R_MARS * up, rtol=0, atol=1e-9)  # nm on 3.4e6 m
    np.testing.assert_allclose(x[3:], 2.0 * np.array(vdir, float), rtol=0, atol=1e-15)


# ---------------------------------------------------------------------------- great circle


def test_reference_mission_range_and_azimuth() -> None:
    """Paper Table 4: range 7.952 deg (docs/design.md s.1: = 471.3 km); heading 70.0 deg."""
    m = Mission()
    s, az = m.target_range_azimuth()
    assert abs(s / DEG - 7.952) <= 0.0005  # to the paper's 3 decimals
    assert abs(s * R_MARS / 1e3 - 471.3) <= 0.05  # to docs/design.md s.1's 0.1 km
    assert abs(az / DEG - 70.0) <= 0.05  # to docs/design.md s.1's 0.1 deg
    assert m.heading == az  # default heading is the azimuth to the target
    assert m.entry_spherical()[5] == az


@pytest.mark.parametrize(
    ("p1", "p2", "angle", "azimuth"),
    [
        ((0, 0), (0, 90), 90.0, 0.0),  # quarter meridian, due north
        ((0, 0), (90, 0), 90.0, 90.0),  # quarter equator, due east
        ((0, 0), (-90, 0), 90.0, -90.0),  # due west
        ((0, 45), (0, -45), 90.0, 180.0),  # due south across the equator
        ((0, 0), (90, 45), 90.0, 45.0),  # cos c = 0; tan az = sin90 cos45 / sin45
        ((10, 0), (190, 0), 180.0, None),  # antipodes (azimuth undefined)
        ((30, 20), (30, 20), 0.0, None),  # same point
        ((0, 0), (60, 0), 60.0, 90.0),  # along the equator the angle is the longitude
        ((123, -30), (123, 40), 70.0, 0.0),  # along a meridian the angle is dlat
    ],
)
def test_known_geometry(p1, p2, angle, azimuth) -> None:
    s, az = great_circle(p1[0] * DEG, p1[1] * DEG, p2[0] * DEG, p2[1] * DEG)
    # haversine s = 2 asin(sqrt(h)) is ill conditioned at s = 180 deg: an O(eps) error in h
    # moves s by 2 sqrt(eps) = 3e-8 rad = 1.7e-6 deg; elsewhere a few ulps (1e-12 deg).
    tol = 1e-5 if angle == 180.0 else 1e-12
    assert abs(s / DEG - angle) <= tol
    if azimuth is not None:
        assert abs(wrap_angle(az - azimuth * DEG)) <= 1e-12


def test_small_separation_is_well_conditioned() -> None:
    """Haversine keeps full relative precision for short arcs (a cosine law would not)."""
    lat = 47.0 * DEG
    for metres in (1.0, 10.0, 1e3):
        dlat = metres / R_MARS
        s, az = great_circle(1.0, lat, 1.0, lat + dlat)
        assert abs(s * R_MARS - metres) <= 1e-9 * metres
        assert abs(az) <= 1e-12


def test_great_circle_symmetry_and_vectorisation() -> None:
    rng = np.random.default_rng(1)
    lon1, lon2 = rng.uniform(-np.pi, np.pi, (2, 50))
    lat1, lat2 = rng.uniform(-1.4, 1.4, (2, 50))
    s12, az12 = great_circle(lon1, lat1, lon2, lat2)
    s21, _ = great_circle(lon2, lat2, lon1, lat1)
    np.testing.assert_allclose(s12, s21, rtol=1e-13, atol=1e-15)
    # agrees with the angle between the position unit vectors (atan2 form, well conditioned)
    u1 = np.stack([np.cos(lat1) * np.cos(lon1), np.cos(lat1) * np.sin(lon1), np.sin(lat1)], -1)
    u2 = np.stack([np.cos(lat2) * np.cos(lon2), np.cos(lat2) * np.sin(lon2), np.sin(lat2)], -1)
    ref = np.arctan2(np.linalg.norm(np.cross(u1, u2), axis=-1), np.sum(u1 * u2, axis=-1))
    # random pairs avoid antipodes here (max s checked below), so 1e-12 rad covers rounding
    assert s12.max() < 3.0
    np.testing.assert_allclose(s12, ref, rtol=0, atol=1e-12)
    # the azimuth is the direction of the great circle: a tiny step along it from point 1
    # reduces the distance to point 2 at the rate d s / d l = -1
    e = np.stack([-np.sin(lon1), np.cos(lon1), np.zeros(50)], -1)
    n = np.stack([-np.sin(lat1) * np.cos(lon1), -np.sin(lat1) * np.sin(lon1), np.cos(lat1)], -1)
    step = 1e-6
    d = np.sin(az12)[:, None] * e + np.cos(az12)[:, None] * n
    p = u1 + step * d
    p /= np.linalg.norm(p, axis=-1, keepdims=True)
    s_new, _ = great_circle(np.arctan2(p[:, 1], p[:, 0]), np.arcsin(p[:, 2]), lon2, lat2)
    # first-order step of 1e-6 rad: second-order remainder ~ step^2 ~ 1e-12
    np.testing.assert_allclose((s_new - s12) / step, -1.0, atol=1e-5)


def test_wrap_angle_range() -> None:
    a = np.linspace(-20, 20, 4001)
    w = wrap_angle(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi + 1e-15)
    # same angle modulo 2 pi: rounding of a % (2 pi) for |a| <= 20 is a few ulps of 20
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-14)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-14)


def test_wrap_angle_documented_endpoint() -> None:
    assert wrap_angle(np.pi) == np.pi


@settings(max_examples=50, deadline=None)
@given(st.lists(sph_states, min_size=1, max_size=8))
def test_velocity_only_conversion_is_the_velocity_part_bit_for_bit(states):
    """``cartesian_velocity`` (what the sensed-drag split uses) is the velocity half of
    ``spherical_to_cartesian`` exactly, for one state and for a batch."""
    sph = np.array(states, dtype=float)
    assert np.array_equal(cartesian_velocity(sph), spherical_to_cartesian(sph)[:, 3:])
    assert np.array_equal(cartesian_velocity(sph[0]), spherical_to_cartesian(sph[0])[3:])
