"""Loader for real MarsGRAM output: LAT*.txt(.gz) multi-profile files and CPEG outN.csv sets.

Every profile becomes an AtmosphereTable on TRUTH_GRID: ln(density) resampled with PCHIP,
extended beyond the file's altitude range by extrapolating ln(density) linearly with the end
scale height fitted (least squares) over the last ``END_FIT_POINTS`` levels; pressure by
hydrostatic integration of the truth density (neither format has pressure) and temperature
p / (rho R); where the file has a temperature (CPEG ``Temp``, linear, held beyond the ends), that
temperature and the ideal-gas pressure rho R T instead, so that the sensed stagnation pressure
measures the table's density either way.

Altitudes are taken as the files give them (``Var_X``, ``HgtMOLA``: height above GRAM's
reference surface, not above the sphere R_MARS), so that a file's 0 km is the table's 0 km.
"""

from __future__ import annotations

import gzip
import io
import re
import tarfile
from abc import abstractmethod
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
from scipy.interpolate import PchipInterpolator

from rhoguide.atmosphere.base import (
    CORRELATION_LENGTH,
    TRUTH_GRID,
    AltitudeGrid,
    AtmosphereTable,
    hydrostatic_pressure,
    sound_speed,
)
from rhoguide.atmosphere.mars import inverse_split_deviation, relative_sigma
from rhoguide.constants import KM, R_GAS_MARS
from rhoguide.errors import ConfigError


class MarsGramError(ConfigError):
    """A MarsGRAM file that cannot be read, or holds values no atmosphere can have; the
    message names the file (and the profile and row where there is one)."""


#: Errors of reading a file that is not what its name says (binary, truncated, not text).
_READ_ERRORS = (OSError, EOFError, UnicodeDecodeError, ValueError, IndexError)


def _check_positive(source: object, columns: dict[str, np.ndarray], starts: np.ndarray | None,
                    names: Sequence[str], what: str = "density") -> None:
    """Raise MarsGramError at the first non-finite or non-positive value of ``names``
    (``starts``: first data row of each profile in a multi-profile file, else None)."""
    for name in names:
        v = columns[name]
        bad = np.nonzero(~(np.isfinite(v) & (v > 0)))[0]
        if bad.size:
            row = int(bad[0])
            where = f"data row {row + 1}"
            if starts is not None:
                where = f"profile {int(np.searchsorted(starts, row, side='right') - 1)}, {where}"
            raise MarsGramError(
                f"{source}: {where}: {name} = {float(v[row])!r} is not a positive finite "
                f"{what} ({bad.size} such values in the file)"
            )


#: Levels (1 km apart in both formats) used to fit each end's scale height.
END_FIT_POINTS = 6
_CSV_NAME = re.compile(r"(?:^|/)out(\d+)\.csv$")


class MarsGramWarning(UserWarning):
    """A MarsGRAM file that loads but is not as GRAM writes it (rows out of altitude order)."""


def _warn_out_of_order(source: object, h: np.ndarray, bounds: Sequence[tuple[int, int]]) -> None:
    """Warn (naming the file, the number of profiles and the first row) when altitudes inside
    a profile do not increase: GRAM writes them in order, so such a file was edited or
    damaged; ``profile_table`` sorts the rows and drops repeated levels."""
    bad = [(k, a + int(np.nonzero(np.diff(h[a:b]) <= 0)[0][0]) + 1)
           for k, (a, b) in enumerate(bounds) if np.any(np.diff(h[a:b]) <= 0)]
    if bad:
        import warnings

        k, row = bad[0]
        warnings.warn(MarsGramWarning(
            f"{source}: altitudes do not increase in {len(bad)} profile(s), first in profile "
            f"{k} at data row {row + 1} ({h[row]:g} km after {h[row - 1]:g} km): the rows are "
            "sorted by altitude and repeated levels dropped; check the file"), stacklevel=3)


def _resample_log(h: np.ndarray, values: np.ndarray, grid_h: np.ndarray) -> np.ndarray:
    """PCHIP in ln(values) inside [h0, h1], linear ln extrapolation with fitted end slopes."""
    y = np.log(values)
    out = PchipInterpolator(h, y, extrapolate=False)(grid_h)
    k = min(END_FIT_POINTS, len(h))
    for sl, mask in ((slice(0, k), grid_h < h[0]), (slice(-k, None), grid_h > h[-1])):
        if np.any(mask):
            slope = np.polyfit(h[sl], y[sl], 1)[0] if k > 1 else 0.0
            end = 0 if sl.start == 0 else -1
            out[mask] = y[end] + slope * (grid_h[mask] - h[end])
    return np.exp(out)


def _lin_hold(h: np.ndarray, values: np.ndarray, grid_h: np.ndarray) -> np.ndarray:
    return np.interp(grid_h, h, values)


def profile_table(
    altitude: np.ndarray,
    density: np.ndarray,
    mean_density: np.ndarray | None = None,
    sigma: np.ndarray | None = None,
    temperature: np.ndarray | None = None,
    grid: AltitudeGrid = TRUTH_GRID,
    rpscale: float = 1.0,
) -> AtmosphereTable:
    """Resample one profile (altitude [m], SI values) to ``grid`` as an AtmosphereTable.

    With a mean, ``perturbation`` is z recovered by inverting GRAM's split transform with
    ``sigma`` (s(h) of docs/design.md s.3 when the file gives none).
    """
    order = np.argsort(altitude)
    h = np.asarray(altitude, dtype=float)[order]
    keep = np.r_[True, np.diff(h) > 0]  # drop repeated levels
    h = h[keep]

    def sel(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else np.asarray(a, dtype=float)[order][keep]

    gh = grid.values
    rho = _resample_log(h, sel(density), gh)  # type: ignore[arg-type]
    mean = sig = z = None
    m_file = sel(mean_density)
    if m_file is not None:
        mean = _resample_log(h, m_file, gh)
        # beyond the file's range the perturbed profile follows the (smooth) mean profile at
        # its end ratio: an end slope fitted to a perturbed profile can even rise with altitude
        # (84 of the 5000 CPEG profiles), and its hydrostatic pressure then grows without bound
        for outside, end in ((gh < h[0], 0), (gh > h[-1], -1)):
            ratio = np.interp(h[end], gh, rho) / np.interp(h[end], gh, mean)
            rho[outside] = mean[outside] * ratio
    p = hydrostatic_pressure(gh, rho)
    t_file = sel(temperature)
    if t_file is None:
        t = p / (rho * R_GAS_MARS)
    else:
        # the file's own temperature, and the pressure of the ideal gas at it: the hydrostatic
        # pressure of the perturbed density beside the file's temperature broke the gas law by
        # up to 34 % at 50-66 km (CPEG), and the stagnation pressure, which senses rho only
        # when p = rho R T, read the density 20-30 % high
        t = _lin_hold(h, t_file, gh)
        p = rho * R_GAS_MARS * t
    if m_file is not None:
        s_file = sel(sigma)
        sig = relative_sigma(gh) if s_file is None else _lin_hold(h, s_file, gh)
        z = inverse_split_deviation(rho / mean - 1.0, sig, rpscale)
    return AtmosphereTable(
        grid,
        rho,
        p,
        t,
        sound_speed(t),
        mean_density=mean,
        perturbation=z,
        relative_sigma=sig,
        rpscale=rpscale,
        correlation_length=CORRELATION_LENGTH,
    )


class MarsGramProfiles(Sequence[AtmosphereTable]):
    """Sequence of MarsGRAM profiles; ``profiles[i]`` is an AtmosphereTable on ``grid``."""

    def __init__(self, source: Path, grid: AltitudeGrid = TRUTH_GRID) -> None:
        self.source = source
        self.grid = grid

    @abstractmethod
    def __len__(self) -> int:
        """Number of profiles in the source."""

    @abstractmethod
    def _load(self, i: int) -> AtmosphereTable:
        """Profile ``i`` (already range-checked) as a table on ``self.grid``."""

    def _index(self, i: int) -> int:
        n = len(self)
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            raise TypeError(f"profile index must be an integer, got {i!r}")
        j = int(i) + n if i < 0 else int(i)
        if not 0 <= j < n:
            raise IndexError(
                f"profile index {i} out of range: {self.source} has {n} profiles, "
                f"valid indices 0..{n - 1} (or -{n}..-1)"
            )
        return j

    def __getitem__(self, i: int | slice) -> AtmosphereTable | list[AtmosphereTable]:  # type: ignore[override]
        if isinstance(i, slice):
            return [self._load(j) for j in range(*i.indices(len(self)))]
        return self._load(self._index(i))

    def __iter__(self) -> Iterator[AtmosphereTable]:
        for j in range(len(self)):
            yield self._load(j)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.source)!r}, {len(self)} profiles)"


class LatProfiles(MarsGramProfiles):
    """A MarsGRAM 2010 LAT*.txt(.gz) file: one header line, then profiles one after another.

    A new profile starts where the altitude *resets* (falls by more than half the file's
    altitude span, back to the first profile's start), not wherever it goes down: a row out
    of order inside a profile stays in it (``profile_table`` sorts by altitude). Every profile
    must have the first one's number of rows, and every density must be finite and positive;
    otherwise :class:`MarsGramError` names the file, the profile and the row.

    Truth DENSTOT, mean DENSAV, relative sigma DENSHI / DENSAV - 1, rpscale 1 (the setting
    the LAT files were generated with; docs/design.md s.3).
    """

    def __init__(self, source: Path, grid: AltitudeGrid = TRUTH_GRID) -> None:
        import warnings

        super().__init__(source, grid)
        opener = gzip.open if source.suffix == ".gz" else open
        try:
            with opener(source, "rt") as f, warnings.catch_warnings():
                warnings.simplefilter("ignore")  # loadtxt's "input contained no data"
                header = f.readline().lstrip("#").split()
                data = np.loadtxt(f, ndmin=2)
        except _READ_ERRORS as exc:
            raise MarsGramError(
                f"{source}: cannot read as a MarsGRAM LAT file ({type(exc).__name__}: "
                f"{str(exc)[:200]})"
            ) from None
        need = ["Var_X", "DENSAV", "DENSHI", "DENSTOT"]
        missing = [c for c in need if c not in header]
        if missing:
            raise MarsGramError(f"{source}: not a MarsGRAM LAT file (columns {missing} missing "
                                f"from the header line {' '.join(header)[:120]!r})")
        if data.size == 0:
            raise MarsGramError(f"{source}: a MarsGRAM LAT header but no data rows")
        if data.shape[1] != len(header):
            raise MarsGramError(f"{source}: {data.shape[1]} columns of data under a header of "
                                f"{len(header)} names")
        col = {c: data[:, header.index(c)] for c in need}
        h = col["Var_X"]
        if not np.all(np.isfinite(h)):
            row = int(np.nonzero(~np.isfinite(h))[0][0])
            raise MarsGramError(f"{source}: data row {row + 1}: Var_X = {h[row]!r} is not a "
                                "finite altitude")
        span = float(h.max() - h.min())
        resets = np.nonzero(np.diff(h) < -0.5 * span)[0] + 1 if span > 0 else np.array([], int)
        starts = np.r_[0, resets, len(h)].astype(int)
        counts = np.diff(starts)
        wrong = np.nonzero(counts != counts[0])[0]
        if wrong.size:
            k = int(wrong[0])
            raise MarsGramError(
                f"{source}: profile {k} (data rows {starts[k] + 1}..{starts[k + 1]}) has "
                f"{counts[k]} rows, profile 0 has {counts[0]} (altitudes {h[0]:g}.."
                f"{h[counts[0] - 1]:g} km): the file is truncated or rows are missing"
            )
        _check_positive(source, col, starts, ("DENSTOT", "DENSAV", "DENSHI"))
        self._bounds = list(zip(starts[:-1].tolist(), starts[1:].tolist(), strict=True))
        _warn_out_of_order(source, h, self._bounds)
        self._col = col

    def __len__(self) -> int:
        return len(self._bounds)

    def _load(self, i: int) -> AtmosphereTable:
        a, b = self._bounds[i]
        c = {k: v[a:b] for k, v in self._col.items()}
        return profile_table(
            c["Var_X"] * KM,
            c["DENSTOT"],
            mean_density=c["DENSAV"],
            sigma=c["DENSHI"] / c["DENSAV"] - 1.0,
            grid=self.grid,
        )


def _parse_cpeg(text: bytes | str, name: str, grid: AltitudeGrid) -> AtmosphereTable:
    import warnings

    try:
        if isinstance(text, bytes):
            text = text.decode()
        lines = text.splitlines()
        header = [c.strip() for c in lines[0].split(",")] if lines else []
        need = ["HgtMOLA", "Denkgm3", "Temp", "DensP"]
        missing = [c for c in need if c not in header]
        if missing:
            raise MarsGramError(f"{name}: not a CPEG MarsGRAM csv (columns {missing} missing)")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data = np.loadtxt(io.StringIO("\n".join(lines[1:])), delimiter=",", ndmin=2)
    except MarsGramError:
        raise
    except _READ_ERRORS as exc:
        raise MarsGramError(f"{name}: cannot read as a CPEG MarsGRAM csv "
                            f"({type(exc).__name__}: {str(exc)[:200]})") from None
    if data.size == 0 or data.shape[1] != len(header):
        raise MarsGramError(f"{name}: {data.shape[0]} data rows of {data.shape[1]} columns "
                            f"under a header of {len(header)} names")
    col = {c: data[:, header.index(c)] for c in need}
    if not np.all(np.isfinite(col["HgtMOLA"])):
        raise MarsGramError(f"{name}: HgtMOLA holds a non-finite altitude")
    _check_positive(name, col, None, ("DensP", "Denkgm3"))
    _check_positive(name, col, None, ("Temp",), what="temperature")
    return profile_table(
        col["HgtMOLA"] * KM,
        col["DensP"],
        mean_density=col["Denkgm3"],
        temperature=col["Temp"],
        grid=grid,
    )


class CsvDirProfiles(MarsGramProfiles):
    """A directory of CPEG ``outN.csv`` files, ordered by N; each file parsed on access."""

    def __init__(self, source: Path, grid: AltitudeGrid = TRUTH_GRID) -> None:
        super().__init__(source, grid)
        files = []
        for p in source.rglob("out*.csv"):
            m = _CSV_NAME.search(p.as_posix())
            if m:
                files.append((int(m.group(1)), p))
        if not files:
            raise MarsGramError(f"{source}: a directory with no MarsGRAM outN.csv files "
                                "(expected out1.csv, out2.csv, ... anywhere below it)")
        self._files = [p for _, p in sorted(files)]

    def __len__(self) -> int:
        return len(self._files)

    def _load(self, i: int) -> AtmosphereTable:
        p = self._files[i]
        return _parse_cpeg(p.read_bytes(), str(p), self.grid)


class CsvTarProfiles(MarsGramProfiles):
    """A .tar(.gz) of CPEG ``outN.csv`` files, ordered by N.

    Nothing is read until first use; then one streaming pass keeps the raw bytes of every
    member (about 46 MB for the 5000-file set: a gzip stream cannot be seeked cheaply), and
    each profile is parsed only when indexed.
    """

    def __init__(self, source: Path, grid: AltitudeGrid = TRUTH_GRID) -> None:
        super().__init__(source, grid)
        try:
            is_tar = tarfile.is_tarfile(source)
        except OSError as exc:
            raise MarsGramError(f"{source}: cannot read ({exc})") from None
        if not is_tar:
            raise MarsGramError(f"{source}: not a tar archive")
        self._raw: list[bytes] | None = None

    def _members(self) -> list[bytes]:
        if self._raw is None:
            found: list[tuple[int, bytes]] = []
            try:
                with tarfile.open(self.source, "r:*") as tar:
                    for m in tar:
                        match = _CSV_NAME.search(m.name)
                        if m.isfile() and match:
                            f = tar.extractfile(m)
                            assert f is not None
                            found.append((int(match.group(1)), f.read()))
            except (OSError, EOFError, tarfile.TarError) as exc:
                raise MarsGramError(f"{self.source}: a damaged archive "
                                    f"({type(exc).__name__}: {exc})") from None
            if not found:
                raise MarsGramError(f"{self.source}: no MarsGRAM outN.csv files in the archive")
            self._raw = [b for _, b in sorted(found, key=lambda t: t[0])]
        return self._raw

    def __len__(self) -> int:
        return len(self._members())

    def _load(self, i: int) -> AtmosphereTable:
        return _parse_cpeg(self._members()[i], f"{self.source}[{i}]", self.grid)


def load_marsgram(path: str | Path, grid: AltitudeGrid = TRUTH_GRID) -> MarsGramProfiles:
    """Open real MarsGRAM output: a LAT*.txt(.gz) file, or a directory / .tar(.gz) of outN.csv.

    Returns a lazy sequence: ``len(profiles)``, ``profiles[i]`` -> AtmosphereTable on ``grid``
    (for CSV sets, index i is the i-th file in numeric order of N).

    Raises FileNotFoundError for a missing path and :class:`MarsGramError` (a ConfigError, so
    a ValueError) for anything that is not readable MarsGRAM output, naming the file.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"MarsGRAM output not found: {p}")
    name = p.name.lower()
    if p.is_dir():
        return CsvDirProfiles(p, grid)
    if name.endswith((".tar.gz", ".tgz", ".tar")):
        return CsvTarProfiles(p, grid)
    if name.endswith((".txt", ".txt.gz")):
        return LatProfiles(p, grid)
    raise MarsGramError(
        f"unknown MarsGRAM format: {p} (expected LAT*.txt[.gz], a directory or .tar.gz of "
        "outN.csv files)"
    )
