"""The shipped paper-preset results are tied to the code (issue 15 item 5).

``scripts/check_shipped_results.py`` re-evaluates ``results/paper-preset/best.pt`` on a subset
of its test cases flown with the current code and compares with ``density_error.json`` within
the sampling error; with ``--pin`` it records the per-case errors of the test cases among the
first 4 cases. This test flies those few cases again and requires the same errors: a change of
the flights, the data set or the network's inference shows here in seconds, and the script
then tells whether the shipped numbers still hold.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
PIN = REPO / "results" / "paper-preset" / "pinned_cases.json"


def _script():
    spec = importlib.util.spec_from_file_location(
        "check_shipped_results", REPO / "scripts" / "check_shipped_results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.skipif(not PIN.exists(), reason="no pinned cases (run the script with --pin)")
def test_pinned_cases_give_the_same_errors(tmp_path):
    import torch

    from rhoguide.learning.model import load_checkpoint

    torch.set_num_threads(1)
    pinned = json.loads(PIN.read_text())
    assert pinned["check"]["ok"], "the pinning run itself disagreed with the shipped numbers"
    mod = _script()
    assert pinned["campaign"] == mod.CAMPAIGN
    want = {c["case_index"]: c for c in pinned["cases"]}
    assert want, "no pinned case"
    ds = mod.fly_dataset(max(want) + 1, tmp_path / "campaign", backend="serial")
    pos = [i for i, c in enumerate(ds["case_index"].values) if int(c) in want]
    net, _ = load_checkpoint(mod.SHIPPED / "best.pt")
    for got in mod.per_case_errors(net, ds, pos):
        ref = want[got["case_index"]]
        assert (got["n_flown"], got["n_ahead"]) == (ref["n_flown"], ref["n_ahead"])
        # the error is insensitive to the flight: a 0.7 % change of L/D moved it by 1e-5
        # relative; 2e-6 catches that with a 5x margin and leaves 20x the float32 rounding of
        # the network's outputs (~1e-7) for another BLAS's summation order
        for k in ("reconstruction_pct", "prediction_pct"):
            assert got[k] == pytest.approx(ref[k], rel=2e-6), (got["case_index"], k)
    assert np.isfinite([c["reconstruction_pct"] for c in pinned["cases"]]).all()
