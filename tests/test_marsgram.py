"""Tests against the real MarsGRAM output in ../shared/data/marsgram (skipped without it)."""

from __future__ import annotations

import gzip
import tarfile
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator

from rhoguide.atmosphere import (
    TRUTH_GRID,
    MarsAtmosphere,
    conditional_density,
    gravity,
    load_marsgram,
)
from rhoguide.constants import DEG

KM = 1e3
TARBALL = "cpeg-montecarlo-rpscale1.tar.gz"
# Independent random sequences (README caveat: the other files reuse LAT60N's sequence;
# measured correlation of their perturbations 1.00, these three ~0.00 with each other).
INDEPENDENT = ["LAT60N", "LAT60S", "LAT80S"]
ALTITUDES_KM = [10, 40, 70, 100]


def _node(h: float | np.ndarray) -> np.ndarray:
    return np.round((np.asarray(h) - TRUTH_GRID.start) / TRUTH_GRID.step).astype(int)


def _raw_lat(path: Path) -> tuple[list[str], np.ndarray]:
    with gzip.open(path, "rt") as f:
        header = f.readline().lstrip("#").split()
        return header, np.loadtxt(f)


def test_lat_loader(marsgram_dir: Path) -> None:
    profiles = load_marsgram(marsgram_dir / "LAT60N.txt.gz")
    assert len(profiles) == 200
    header, raw = _raw_lat(marsgram_dir / "LAT60N.txt.gz")
    for i in (0, 199, -1):
        tab = profiles[i]
        assert tab.grid == TRUTH_GRID and tab.rpscale == 1.0
        j = i % 200
        rows = raw[156 * j : 156 * (j + 1)]
        h = rows[:, header.index("Var_X")] * KM
        inside = (h >= TRUTH_GRID.start) & (h <= TRUTH_GRID.stop)
        # PCHIP in ln(rho) passes through the 1 km file levels (rounding only)
        np.testing.assert_allclose(
            tab.density[_node(h[inside])], rows[inside, header.index("DENSTOT")], rtol=1e-12
        )
        np.testing.assert_allclose(
            tab.mean_density[_node(h[inside])], rows[inside, header.index("DENSAV")], rtol=1e-12
        )
        for a in (tab.density, tab.pressure, tab.temperature, tab.relative_sigma):
            assert np.all(np.isfinite(a)) and np.all(a > 0)
    with pytest.raises(IndexError, match=r"0\.\.199"):
        profiles[200]
    assert len(profiles[:3]) == 3


def test_loader_pressure_is_hydrostatic(marsgram_dir: Path) -> None:
    tab = load_marsgram(marsgram_dir / "LAT60N.txt.gz")[3]
    h = TRUTH_GRID.values
    # p(h) - p(top) = integral of rho g from h to the top; trapezoid on the 250 m grid differs
    # from the loader's log-linear-exact segments by ~(dh/H)^2/12 ~ 1e-4 with H >= 7 km; 1e-3.
    w = tab.density * gravity(h)
    seg = 0.5 * (w[1:] + w[:-1]) * TRUTH_GRID.step
    above = np.r_[np.cumsum(seg[::-1])[::-1], 0.0]
    np.testing.assert_allclose(tab.pressure - tab.pressure[-1], above, rtol=1e-3)


def test_tarball_loader(marsgram_dir: Path) -> None:
    profiles = load_marsgram(marsgram_dir / TARBALL)
    assert len(profiles) == 5000
    with tarfile.open(marsgram_dir / TARBALL) as tar:
        member = tar.extractfile("MonteCarlo/out2.csv")
        assert member is not None
        text = member.read().decode().splitlines()
    header = text[0].split(",")
    rows = np.loadtxt(text[1:], delimiter=",")
    h = rows[:, header.index("HgtMOLA")] * KM
    tab = profiles[1]  # index 1 -> out2.csv (numeric order of N, starting at out1)
    dens = rows[:, header.index("DensP")]
    # at the grid nodes the table is PCHIP of ln(DensP) (rounding only)
    order = np.argsort(h)
    pchip = PchipInterpolator(h[order], np.log(dens[order]), extrapolate=False)
    g = TRUTH_GRID.values
    inside = (g >= h.min()) & (g <= h.max())
    np.testing.assert_allclose(tab.density[inside], np.exp(pchip(g[inside])), rtol=1e-12)
    # off the nodes (file levels at x.27 km) the table is log-linear between 250 m nodes: its
    # error is dh^2/8 |ln(rho)''| with 1 km wiggles of ~10 %: about 1 %, so 2 %.
    np.testing.assert_allclose(tab.density_at(h), dens, rtol=2e-2)
    # temperature is interpolated linearly twice (file -> 250 m nodes -> file levels): the
    # second pass cuts the corners of the 1 km polyline by up to ~0.2 K of ~120 K, so 3e-3.
    np.testing.assert_allclose(tab.state(h).temperature, rows[:, header.index("Temp")], rtol=3e-3)
    with pytest.raises(IndexError, match=r"0\.\.4999"):
        profiles[5000]


def test_csv_directory_loader(marsgram_dir: Path, tmp_path: Path) -> None:
    with tarfile.open(marsgram_dir / TARBALL) as tar:
        for n in (10, 2, 1):
            member = tar.extractfile(f"MonteCarlo/out{n}.csv")
            assert member is not None
            (tmp_path / f"out{n}.csv").write_bytes(member.read())
    from_dir = load_marsgram(tmp_path)
    from_tar = load_marsgram(marsgram_dir / TARBALL)
    assert len(from_dir) == 3
    for i, n in enumerate((1, 2, 10)):  # numeric order, not lexical
        np.testing.assert_array_equal(from_dir[i].density, from_tar[n - 1].density)


def test_loader_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_marsgram(tmp_path / "missing.txt.gz")
    bad = tmp_path / "profile.nc"
    bad.write_text("x")
    with pytest.raises(ValueError, match="unknown MarsGRAM format"):
        load_marsgram(bad)
    with pytest.raises(ValueError, match="outN.csv"):
        load_marsgram(tmp_path)


def test_fitted_mean_matches_files(marsgram_dir: Path) -> None:
    for name, lat in (("LAT00N", 0.0), ("LAT60N", 60.0), ("LAT80S", -80.0)):
        header, raw = _raw_lat(marsgram_dir / f"{name}.txt.gz")
        h = raw[:156, header.index("Var_X")] * KM
        h = h[h >= TRUTH_GRID.start]
        mean = MarsAtmosphere(latitude=lat * DEG, rpscale=0.0).mean_state(h).density
        av = raw[:156, header.index("DENSAV")][-len(h) :]
        # the 5 km B-spline fit leaves at most 2.6 % in ln rho (scripts/fit_mars_mean.py)
        np.testing.assert_allclose(mean, av, rtol=0.03)


def _spread_and_length(perturbation: np.ndarray, x: np.ndarray, h0: float) -> tuple[float, float]:
    """std of rho/mean - 1 at h0, and the correlation length fitted to the lag autocorrelation.

    Lags 1..8 km (below each reference level), pooled over reference levels within +-10 km of h0
    (kept >= 8 km so every lag stays on the grid); L from a least-squares fit of
    ln r(k) = -k / L through the origin.
    """
    spread = float(np.std(x[:, _node(h0)]))
    refs = np.arange(max(h0 / KM - 10, 8), h0 / KM + 11) * KM
    lags = np.arange(1, 9)
    r = np.array(
        [
            np.corrcoef(
                perturbation[:, _node(refs)].ravel(), perturbation[:, _node(refs - k * KM)].ravel()
            )[0, 1]
            for k in lags
        ]
    )
    return spread, float(-np.sum(lags**2) / np.sum(lags * np.log(r)))


def test_statistics_match_real_files(marsgram_dir: Path) -> None:
    real = [t for name in INDEPENDENT for t in load_marsgram(marsgram_dir / f"{name}.txt.gz")]
    model = [MarsAtmosphere(seed=s, rpscale=1.0).table() for s in range(2000)]
    stats = {}
    for label, tabs in (("real", real), ("model", model)):
        z = np.array([t.perturbation for t in tabs])
        x = np.array([t.density / t.mean_density - 1.0 for t in tabs])
        stats[label] = [_spread_and_length(z, x, h * KM) for h in ALTITUDES_KM]
    # 15 % (the brief's tolerance): with 600 independent real profiles and 2000 model ones,
    # the sampling error of the spread is ~3 % and of the pooled correlation length ~5 %.
    for h, (s_real, l_real), (s_mod, l_mod) in zip(
        ALTITUDES_KM, stats["real"], stats["model"], strict=True
    ):
        assert s_mod == pytest.approx(s_real, rel=0.15), f"spread at {h} km"
        assert l_mod == pytest.approx(l_real, rel=0.15), f"correlation length at {h} km"


def test_conditional_density_on_real_profile(marsgram_dir: Path) -> None:
    tab = load_marsgram(marsgram_dir / "LAT60N.txt.gz")[17]
    h = TRUTH_GRID.values
    hv = 55 * KM
    pred = conditional_density(tab, hv, h)
    np.testing.assert_allclose(pred[h >= hv], tab.density[h >= hv], rtol=1e-14)  # rounding
    assert np.all(np.isfinite(pred)) and np.all(pred > 0)
