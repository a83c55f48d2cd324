"""Malformed inputs end in one clear message and a non-zero exit, never a traceback and never
silently accepted (issue 15 item 20). ``scripts/bad_inputs.py`` tries the full list through
real subprocesses and writes the table in docs/hardening.md; the cases here are the fast ones,
in process."""

from __future__ import annotations

import pytest

from rhoguide.campaign.dispersions import parse_dispersions
from rhoguide.errors import ConfigError


@pytest.mark.parametrize(("spec", "match"), [
    ("uniform:rpscale=1..2", "rpscale = '1..2': one number"),
    ("uniform:thermal_sd=1..3", "thermal_sd = '1..3': one number"),
    ("uniform:dust=0.1..0.5,dust=0.2..0.3", "dust is given twice"),
    ("uniform:wave=1..2,wave_offset=1.5..2", "wave_offset is given twice"),
])
def test_dispersion_specs_that_were_silently_reinterpreted(spec, match):
    with pytest.raises(ConfigError, match=match):
        parse_dispersions(spec)


def test_single_values_still_parse():
    s = parse_dispersions("uniform:dust=0.5..1,wave=2,rpscale=1")
    assert s.rpscale == 1.0 and s.wave_offset == (2.0, 2.0)
