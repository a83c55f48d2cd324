"""Model hand-off cost: start-up of the ``lstm`` estimator from the shipped ``.npz`` export
(NumPy only) against the ``.pt`` checkpoint (imports torch), whole ``rhoguide fly`` runs with
each, and the file sizes.

Usage: .venv/bin/python benchmarks/bench_export.py [--repeat 5] [--onnx]

Each sample is one new Python process; the cases alternate so that a busy machine affects them
alike. ``estimator from ...``: the process first imports what a flight imports anyway (the
simulation stack, xarray, the estimator module), then times building ``LSTMEstimator`` from the
file (``time.perf_counter``): the difference is torch. ``import ...``: the import alone.
``fly ...``: the wall time of ``rhoguide fly --estimator lstm --json`` (nominal atmosphere)
with the default model (the .npz) and with ``--model`` the .pt. Reports the median and the range
of ``--repeat`` samples [s] and whether torch was imported. ``--onnx`` also exports the shipped
model to ONNX in a temporary folder and reports its size (needs ``rhoguide[onnx]``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from rhoguide.learning.estimator import DEFAULT_CHECKPOINT, DEFAULT_EXPORT

_BUILD = """
import json, sys, time
{preload}
t = time.perf_counter()
{body}
print(json.dumps({{"s": time.perf_counter() - t, "torch": "torch" in sys.modules}}))
"""
_STACK = "import xarray, rhoguide.simulation, rhoguide.learning.estimator as e"
_FLY = ("import sys\nfrom rhoguide.cli import app\nsys.argv = ['rhoguide', 'fly', "
        "'--estimator', 'lstm', '--json'{extra}]\ntry:\n    app()\nexcept SystemExit:\n"
        "    pass")
CASES: dict[str, tuple[str, str]] = {
    "import rhoguide": ("", "import rhoguide"),
    "import torch": ("", "import torch"),
    "estimator from .npz": (_STACK, f"e.LSTMEstimator({str(DEFAULT_EXPORT)!r})"),
    "estimator from .pt": (_STACK, f"e.LSTMEstimator({str(DEFAULT_CHECKPOINT)!r})"),
    "fly lstm (.npz default)": ("", _FLY.format(extra="")),
    "fly lstm --model .pt": ("", _FLY.format(extra=f", '--model', {str(DEFAULT_CHECKPOINT)!r}")),
}


def _sample(preload: str, body: str) -> dict:
    code = _BUILD.format(preload=preload, body=body)
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--onnx", action="store_true")
    a = ap.parse_args()
    samples: dict[str, list[dict]] = {k: [] for k in CASES}
    for _ in range(a.repeat):
        for name, (preload, body) in CASES.items():
            samples[name].append(_sample(preload, body))
    print(f"{'case':24s} {'median s':>9s} {'min s':>7s} {'max s':>7s}  torch imported")
    for name, rows in samples.items():
        s = [r["s"] for r in rows]
        print(f"{name:24s} {statistics.median(s):9.3f} {min(s):7.3f} {max(s):7.3f}  "
              f"{any(r['torch'] for r in rows)}")
    print(f"{DEFAULT_CHECKPOINT.name}: {DEFAULT_CHECKPOINT.stat().st_size} bytes; "
          f"{DEFAULT_EXPORT.name}: {DEFAULT_EXPORT.stat().st_size} bytes")
    if a.onnx:
        from rhoguide.learning.onnx_export import export_onnx

        with tempfile.TemporaryDirectory() as tmp:
            p = export_onnx(DEFAULT_CHECKPOINT, Path(tmp) / "lstm_quick.onnx")
            print(f"{p.name}: {p.stat().st_size} bytes")


if __name__ == "__main__":
    main()
