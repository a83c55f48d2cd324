"""Frames and state conversions (Mars-fixed Cartesian <-> spherical), great-circle geometry.

Conventions (paper section III): Mars-centred Mars-fixed axes (x to the prime meridian on the
equator, z along the spin axis). Spherical state (r, lon, lat, V, gamma, psi): flight-path angle
gamma positive above the local horizon, heading psi clockwise from north. All angles in radians.
Functions are vectorised over leading dimensions.
"""

from __future__ import annotations

import numpy as np


def spherical_to_cartesian(sph: np.ndarray) -> np.ndarray:
    """(..., 6) [r, lon, lat, V, gamma, psi] -> (..., 6) [x, y, z, vx, vy, vz] Mars-fixed."""
    sph = np.asarray(sph, dtype=float)
    out = np.empty(sph.shape)
    up = _velocity_and_up(sph, out[..., 3:])
    r = sph[..., 0]
    for k in range(3):
        out[..., k] = r * up[k]
    return out


def cartesian_velocity(sph: np.ndarray) -> np.ndarray:
    """(..., 6) [r, lon, lat, V, gamma, psi] -> (..., 3) Mars-fixed velocity [vx, vy, vz]
    (the velocity part of ``spherical_to_cartesian``, without the position)."""
    sph = np.asarray(sph, dtype=float)
    out = np.empty(sph.shape[:-1] + (3,))
    _velocity_and_up(sph, out)
    return out


def _velocity_and_up(sph: np.ndarray, vel: np.ndarray) -> tuple[np.ndarray, ...]:
    """Write the Mars-fixed velocity of spherical states into ``vel`` (..., 3) and return the
    local up unit vector's three components. Velocity = V sin(gamma) up + V cos(gamma)
    (sin(psi) east + cos(psi) north), with up, east, north the local unit vectors."""
    lon, lat, v, gam, psi = (sph[..., k] for k in range(1, 6))
    cl, sl, cp, sp = np.cos(lon), np.sin(lon), np.cos(lat), np.sin(lat)
    up = (cp * cl, cp * sl, sp)
    east = (-sl, cl)  # the east vector has no z component
    north = (-sp * cl, -sp * sl, cp)
    vu = v * np.sin(gam)
    vh = v * np.cos(gam)
    ve = vh * np.sin(psi)
    vn = vh * np.cos(psi)
    for k in range(2):
        vel[..., k] = vu * up[k] + ve * east[k] + vn * north[k]
    vel[..., 2] = vu * up[2] + vn * north[2]
    return up


def cartesian_to_spherical(x: np.ndarray) -> np.ndarray:
    """(..., 6) Mars-fixed Cartesian -> (..., 6) [r, lon, lat, V, gamma, psi]."""
    x = np.asarray(x, dtype=float)
    px, py, pz, vx, vy, vz = np.moveaxis(x, -1, 0)
    r = np.sqrt(px * px + py * py + pz * pz)
    lon = np.arctan2(py, px)
    lat = np.arcsin(np.clip(pz / r, -1.0, 1.0))
    v = np.sqrt(vx * vx + vy * vy + vz * vz)
    cl, sl, cp, sp = np.cos(lon), np.sin(lon), np.cos(lat), np.sin(lat)
    vu = (vx * px + vy * py + vz * pz) / r
    ve = -sl * vx + cl * vy
    vn = -sp * cl * vx - sp * sl * vy + cp * vz
    gam = np.arcsin(np.clip(vu / np.maximum(v, 1e-300), -1.0, 1.0))
    psi = np.arctan2(ve, vn)
    return np.stack([r, lon, lat, v, gam, psi], axis=-1)


def great_circle(lon1, lat1, lon2, lat2) -> tuple[np.ndarray, np.ndarray]:
    """Central angle [rad] and initial azimuth [rad, clockwise from north] from point 1 to 2."""
    dlon = np.asarray(lon2) - np.asarray(lon1)
    c1, s1, c2, s2 = np.cos(lat1), np.sin(lat1), np.cos(lat2), np.sin(lat2)
    # haversine for the angle (well conditioned for small separations)
    h = np.sin((np.asarray(lat2) - lat1) / 2) ** 2 + c1 * c2 * np.sin(dlon / 2) ** 2
    angle = 2.0 * np.arcsin(np.sqrt(np.clip(h, 0.0, 1.0)))
    az = np.arctan2(np.sin(dlon) * c2, c1 * s2 - s1 * c2 * np.cos(dlon))
    return angle, az


def wrap_angle(a):
    """Wrap to (-pi, pi]."""
    return np.pi - (np.pi - np.asarray(a)) % (2.0 * np.pi)
