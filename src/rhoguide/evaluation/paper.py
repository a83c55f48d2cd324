"""Published values of Rataczak, Amato & McMahon (2023), for side-by-side comparison.

Source: J. A. Rataczak, D. Amato, J. W. McMahon, "Density Estimation for Entry Guidance
Problems using Deep Learning", AIAA (2023) (see ``CITATION.cff``); the values were read from
the manuscript's tables.
Table 7 ("Statistics for terminal range-to-go magnitude for each density estimation method",
``tab:s_stats``) and Table 9 (the same with noisy measurements, ``tab:s_stats_noisy``), each
from 5000-case Monte Carlo simulations. Values in km, as printed (2 decimals).
Keys are rhoguide estimator names.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

SOURCE: str = (
    "Rataczak, Amato & McMahon (2023), 'Density Estimation for Entry Guidance Problems "
    "using Deep Learning', AIAA"
)


@dataclass(frozen=True)
class PaperStats:
    """One row of the paper's range-to-go magnitude table [km]."""

    mean_km: float
    std_km: float
    p01_km: float
    p99_km: float
    source: str = ""


#: The paper's method names for our estimator names.
METHOD_LABELS: Mapping[str, str] = MappingProxyType(
    {
        "exponential": "Exponential",
        "fading-memory": "Exponential w/ Filter",
        "lstm": "LSTM",
    }
)

_T7 = f"{SOURCE}, Table 7 (noiseless)"
_T9 = f"{SOURCE}, Table 9 (noisy measurements)"

#: Table 7: noiseless measurements.
TABLE7_NOISELESS: Mapping[str, PaperStats] = MappingProxyType(
    {
        "exponential": PaperStats(2.93, 2.44, 0.04, 10.13, _T7),
        "fading-memory": PaperStats(1.02, 1.66, 0.02, 8.03, _T7),
        "lstm": PaperStats(0.17, 0.18, 0.01, 1.23, _T7),
    }
)

#: Table 9: noisy measurements (Table 8 noise levels). The exponential model uses no
#: measurements, so its row repeats Table 7.
TABLE9_NOISY: Mapping[str, PaperStats] = MappingProxyType(
    {
        "exponential": PaperStats(2.93, 2.44, 0.04, 10.13, _T9),
        "fading-memory": PaperStats(1.03, 1.66, 0.02, 9.15, _T9),
        "lstm": PaperStats(0.44, 0.48, 0.01, 2.46, _T9),
    }
)

#: Text claims (not tabulated): noiseless LSTM, all 5000 cases inside the 2 km circle
#: (Results); curriculum stopped after 13 outer iterations with final mu = 0.17 km,
#: sigma = 0.18 km, tolerance epsilon = 3 % (s. "Curriculum Learning with FNPEG Guidance");
#: LSTM density error <= 1 % at all target altitudes by guidance start (Fig. 6 text).
LSTM_NOISELESS_WITHIN_2KM: float = 1.0
CURRICULUM_ITERATIONS: int = 13
CURRICULUM_EPSILON: float = 0.03


def paper_table(noisy: bool = False) -> Mapping[str, PaperStats]:
    """Table 9 when ``noisy`` else Table 7."""
    return TABLE9_NOISY if noisy else TABLE7_NOISELESS


def method_label(name: str) -> str:
    """The paper's method name for an estimator name (the name itself when unknown)."""
    return METHOD_LABELS.get(name, name)
