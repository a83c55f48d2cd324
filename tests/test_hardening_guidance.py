"""The paper's FNPEG stopping rule in the paper's units (issue 15 item 11).

The paper stops the corrector when |z dz/dsigma0| <= 1e-6 with z and sigma0 in degrees. The
ratio dz/dsigma0 is the same in degrees and radians, so the product in degrees is 180/pi
times the product in radians: a rule applied in radians accepts 57x larger products.
"""

from __future__ import annotations

import numpy as np
import pytest

from rhoguide.constants import DEG
from rhoguide.guidance.fnpeg import GuidanceConfig
from test_guidance import CONFIG, nominal, planar, solve, start_state  # noqa: F401

RAD_TO_DEG = 180.0 / np.pi


def test_paper_rule_tolerance_is_converted_from_degrees():
    paper = GuidanceConfig(stop_rule="paper", tolerance=1e-6)
    # one multiplication by pi/180: float64 round-off only
    assert paper.kernel_tolerance == pytest.approx(1e-6 * np.pi / 180.0, rel=1e-12)
    assert GuidanceConfig(stop_rule="miss", tolerance=1e-6).kernel_tolerance == 1e-6


def _product_deg(sig: float, nav, row) -> float:
    """|z dz/dsigma0| in degrees at sigma0 = sig, dz by the corrector's forward difference."""
    h = CONFIG.fd_step if sig + CONFIG.fd_step <= np.pi else -CONFIG.fd_step
    z = planar(sig, nav, row)
    dz = (planar(sig + h, nav, row) - z) / h
    return abs(z * RAD_TO_DEG * dz)


def test_paper_rule_accepts_only_what_the_paper_accepts(start_state):  # noqa: F811
    """From a guess whose product is 0.3-0.9e-6 in radians (a radians rule stops at once) but
    17-52e-6 in degrees, the corrector must go on until the product in degrees is <= 1e-6."""
    nav, _, row = start_state
    root = solve([nav], row[None], [90 * DEG])[0][0]
    guess = None
    for d in np.arange(1.0, 80.0, 0.5) * DEG:
        p_rad = _product_deg(root + d, nav, row) / RAD_TO_DEG
        if 0.3e-6 <= p_rad <= 0.9e-6:
            guess = root + d
            break
    assert guess is not None, "no guess with a radians product of 0.3-0.9e-6"
    cfg = GuidanceConfig(stop_rule="paper", tolerance=1e-6)
    sig, z, npred, flag = solve([nav], row[None], [guess], stop_rule=1,
                                tol=cfg.kernel_tolerance)
    assert flag[0] == 0 and npred[0] > 2  # it iterated past the first two predictions
    assert _product_deg(sig[0], nav, row) <= 1e-6

