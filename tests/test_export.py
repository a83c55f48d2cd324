"""Model hand-off (issue 13 item 5): ``rhoguide export``, the ``.npz`` flown without torch, the
shipped export beside the shipped checkpoint, and the ONNX graph against the NumPy stepper."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rhoguide.cli import app
from rhoguide.errors import ConfigError
from rhoguide.learning import estimator as est_mod
from rhoguide.learning.dataset import synthetic_cases
from rhoguide.learning.estimator import DEFAULT_CHECKPOINT, DEFAULT_EXPORT, LSTMEstimator
from rhoguide.learning.export import (
    NPZ_FORMAT,
    ModelArrays,
    export_npz,
    load_npz,
    save_npz,
    sha256_file,
)
from rhoguide.learning.inference import NumpyLSTMStepper

REEXPORT = ("re-export the shipped model: rhoguide export --model "
            "src/rhoguide/data/lstm_quick.pt --format npz --out src/rhoguide/data/lstm_quick.npz")


@pytest.fixture(scope="module")
def pt_arrays() -> ModelArrays:
    from rhoguide.learning.export import arrays_from_model
    from rhoguide.learning.model import load_checkpoint

    model, meta = load_checkpoint(DEFAULT_CHECKPOINT)
    return arrays_from_model(model, meta)


@pytest.fixture(scope="module")
def features() -> np.ndarray:
    """Raw measurement sequences (8 cases, 40 steps, NaN padded) of the synthetic generator."""
    ds = synthetic_cases(n_case=8, n_step=40, seed=3)
    return np.asarray(ds["features"].values, dtype=np.float64)


def _assert_same_arrays(a: ModelArrays, b: ModelArrays) -> None:
    assert a.config == b.config
    assert sorted(a.state) == sorted(b.state)
    for k in a.state:
        assert a.state[k].dtype == b.state[k].dtype, k
        np.testing.assert_array_equal(a.state[k], b.state[k], err_msg=k)


def test_shipped_export_is_the_shipped_checkpoint(pt_arrays):
    """The npz beside the .pt was exported from it (recorded hash) and holds the same bits."""
    npz = load_npz(DEFAULT_EXPORT)
    assert npz.meta["source"]["sha256"] == sha256_file(DEFAULT_CHECKPOINT), REEXPORT
    _assert_same_arrays(npz, pt_arrays)
    # what NumPy inference needs beyond the weights travels too
    assert npz.config.spread and npz.config.inputs == "deviation"
    assert npz.config.baseline == "measured"
    for k in ("spread_q68", "spread_q95", "reference", "feature_mean", "target_std"):
        assert k in npz.state, k
    for k in ("training_config", "spread_calibration", "rhoguide_version", "torch_version",
              "split", "epoch"):
        assert npz.meta[k] == pt_arrays.meta[k], k
    assert "optimizer_state" not in npz.meta


def test_export_round_trip_atomic_and_refusals(pt_arrays, tmp_path):
    out = export_npz(DEFAULT_CHECKPOINT, tmp_path / "m.npz")
    _assert_same_arrays(load_npz(out), pt_arrays)
    assert [p.name for p in tmp_path.iterdir()] == ["m.npz"]  # no temporary left behind
    with pytest.raises(ConfigError, match="already an npz export"):
        export_npz(out, tmp_path / "again.npz")
    # a truncated archive, an archive of something else, a newer format: clear errors
    bad = tmp_path / "cut.npz"
    bad.write_bytes(out.read_bytes()[:1000])
    with pytest.raises(ConfigError, match="cut.npz cannot be read"):
        load_npz(bad)
    other = tmp_path / "other.npz"
    np.savez(other, meta=np.array(json.dumps({"format": "something"})))
    with pytest.raises(ConfigError, match="not an exported rhoguide density-LSTM"):
        load_npz(other)
    newer = tmp_path / "newer.npz"
    np.savez(newer, meta=np.array(json.dumps({"format": NPZ_FORMAT, "format_version": 99})))
    with pytest.raises(ConfigError, match="format_version = 99"):
        load_npz(newer)
    state = dict(pt_arrays.state)
    del state["spread_q95"]
    with pytest.raises(ConfigError, match="lack spread_q95"):
        ModelArrays(pt_arrays.config, state)
    # an archive that lost an array names the file and the array
    with np.load(out) as z:
        kept = {k: z[k] for k in z.files if k != "state/spread_q95"}
    np.savez(tmp_path / "lost.npz", **kept)
    with pytest.raises(ConfigError, match="lost.npz: model arrays lack spread_q95"):
        load_npz(tmp_path / "lost.npz")


def test_non_json_metadata_is_named_not_fatal(pt_arrays, tmp_path):
    meta = dict(pt_arrays.meta, rng=object())
    back = load_npz(save_npz(tmp_path / "m.npz", ModelArrays(pt_arrays.config,
                                                             pt_arrays.state, meta)))
    assert back.meta["dropped_meta"] == ["rng"] and "rng" not in back.meta


def _fly_cases(**options):
    from rhoguide.campaign.dispersions import DispersionSpec, draw_many, truth_table
    from rhoguide.campaign.truth import truth_site
    from rhoguide.guidance.fnpeg import GuidanceConfig
    from rhoguide.mission import Mission
    from rhoguide.sensors import NoiseModel
    from rhoguide.simulation import simulate
    from rhoguide.vehicle import Vehicle

    spec, mission = DispersionSpec.paper(), Mission()
    lat, lon = truth_site(mission)
    truth = [truth_table(p, spec, lat, lon) for p in draw_many(spec, 7, range(3))]
    est = LSTMEstimator(**options)
    res = simulate(mission, Vehicle(), GuidanceConfig(), truth, est, noise=NoiseModel(),
                   noise_seeds=[11, 12, 13])
    return res, est


def test_npz_flies_the_same_numbers_as_the_checkpoint():
    """Same arrays through the same NumPy code: the misses agree to the last bit (asserted to
    1e-9 km, far below anything physical), and so do the guard's counters and the bands."""
    res_pt, est_pt = _fly_cases(checkpoint=DEFAULT_CHECKPOINT)
    res_npz, est_npz = _fly_cases(checkpoint=DEFAULT_EXPORT)
    assert np.all(res_pt.status == res_npz.status)
    np.testing.assert_allclose(res_npz.miss / 1e3, res_pt.miss / 1e3, rtol=0, atol=1e-9)
    d_pt, d_npz = est_pt.diagnostics(), est_npz.diagnostics()
    assert d_pt and sorted(d_pt) == sorted(d_npz)
    for k in d_pt:
        np.testing.assert_array_equal(d_npz[k], d_pt[k], err_msg=k)
    for level in (0.68, 0.95):
        lo_pt, hi_pt = est_pt.band(level)
        lo_npz, hi_npz = est_npz.band(level)
        np.testing.assert_array_equal(lo_npz, lo_pt)
        np.testing.assert_array_equal(hi_npz, hi_pt)
    assert est_npz.checkpoint == DEFAULT_EXPORT and est_npz.meta["spread_calibration"]


def test_default_is_the_export_and_a_stale_one_falls_back(tmp_path, monkeypatch):
    assert LSTMEstimator().checkpoint == DEFAULT_EXPORT
    # an export whose recorded source is not the checkpoint beside it: warn, fly the .pt
    from rhoguide.learning.model import load_checkpoint, save_checkpoint

    model, meta = load_checkpoint(DEFAULT_CHECKPOINT)
    pt = save_checkpoint(tmp_path / "lstm_quick.pt", model, epoch=99)  # another checkpoint
    npz = tmp_path / "lstm_quick.npz"
    npz.write_bytes(DEFAULT_EXPORT.read_bytes())
    monkeypatch.setattr(est_mod, "DEFAULT_CHECKPOINT", pt)
    monkeypatch.setattr(est_mod, "DEFAULT_EXPORT", npz)
    with pytest.warns(UserWarning, match="was not exported from"):
        assert LSTMEstimator().checkpoint == pt
    pt.unlink()  # only the export installed: fly it
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert LSTMEstimator().checkpoint == npz


def test_npz_on_the_torch_backend(features):
    """An npz rebuilt as a torch model steps like the NumPy stepper (float32 LSTM in torch,
    float64 in NumPy: 1e-6 in eta, the stepper docstring measures 1.6e-7)."""
    np_est = LSTMEstimator(DEFAULT_EXPORT, dtype=np.float64, guard=False)
    th_est = LSTMEstimator(DEFAULT_EXPORT, backend="torch", guard=False)
    n = features.shape[0]
    np_est.reset(n)
    th_est.reset(n)
    for t in range(features.shape[1]):
        active = np.isfinite(features[:, t, 0])
        x = np.nan_to_num(features[:, t])
        np_est.update(x, active)
        th_est.update(x, active)
    np.testing.assert_allclose(th_est.eta, np_est.eta, rtol=0, atol=1e-6)


_NO_TORCH = """
import importlib.abc, sys

class _Block(importlib.abc.MetaPathFinder):  # as if torch were not installed
    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ImportError("torch is blocked in this test")
        return None

sys.meta_path.insert(0, _Block())
import rhoguide
assert "torch" not in sys.modules, "import rhoguide"
f = rhoguide.fly(estimator="exponential")
assert "torch" not in sys.modules, "fly exponential"
f = rhoguide.fly(estimator="lstm", model=sys.argv[1], noise=True, seed=2)
assert f.status == "landed", f.status
assert "torch" not in sys.modules, "fly lstm npz"
from rhoguide.cli import app
sys.argv = ["rhoguide", "campaign", "--estimator", "lstm", "--cases", "2", "--backend",
            "serial", "--out", sys.argv[2]]
try:
    app()
except SystemExit as exc:
    assert exc.code == 0, exc.code
assert "torch" not in sys.modules, "campaign lstm (default model)"
print("ok")
"""


def test_flying_the_npz_never_imports_torch(tmp_path):
    """With torch made unimportable, the package, a non-LSTM flight, an LSTM flight of an
    export and an LSTM campaign of the shipped (default) model all run."""
    out = subprocess.run([sys.executable, "-c", _NO_TORCH, str(DEFAULT_EXPORT),
                          str(tmp_path / "camp")], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]


def test_cli_export_npz_and_fly_it(tmp_path):
    r = CliRunner().invoke(app, ["export", "--model", str(DEFAULT_CHECKPOINT), "--format",
                                 "npz", "--out", str(tmp_path / "m.npz"), "--json"])
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    assert info["format"] == "npz" and Path(info["out"]).is_file()
    assert info["sha256"] == sha256_file(info["out"]) and info["bytes"] > 0
    fly = ["fly", "--estimator", "lstm", "--json", "--seed", "4"]
    a = CliRunner().invoke(app, [*fly, "--model", info["out"]])
    b = CliRunner().invoke(app, [*fly, "--model", str(DEFAULT_CHECKPOINT)])
    assert a.exit_code == 0 and b.exit_code == 0, (a.output, b.output)
    miss_a, miss_b = json.loads(a.stdout)["miss_km"], json.loads(b.stdout)["miss_km"]
    assert abs(miss_a - miss_b) <= 1e-9, (miss_a, miss_b)  # bit-identical, see above


@pytest.mark.parametrize("args, message", [
    (["--model", "nowhere.pt", "--format", "npz"], "no such file"),
    (["--model", str(DEFAULT_EXPORT), "--format", "npz", "--out", "x.npz"],
     "already an npz export"),
    (["--model", str(DEFAULT_CHECKPOINT), "--format", "npz", "--out", "x.bin"],
     "needs the suffix .npz"),
    (["--model", str(DEFAULT_CHECKPOINT), "--format", "zip"], "zip"),
])
def test_cli_export_refusals(args, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["export", *args])
    assert r.exit_code == 2 and message in r.output, r.output
    assert "Traceback" not in r.output


def test_cli_export_not_a_checkpoint(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    r = CliRunner().invoke(app, ["export", "--model", str(junk), "--format", "npz"])
    assert r.exit_code == 2 and "junk.pt cannot be read" in r.output, r.output


def test_onnx_matches_the_numpy_stepper(features, tmp_path):
    """The ONNX graph, run by ONNX Runtime over whole sequences and one step at a time with its
    state carried, against the float64 NumPy stepper. eta: 1e-6 (both run the LSTM of float32
    weights; torch's float32 forward and the float64 stepper differ by 1.6e-7, the stepper
    docstring). ln sigma: 2e-3: the spread head multiplies the 64 float32 hidden outputs
    (|h| <= 1, relative rounding 6e-8) by weights up to ~500, 64 * 500 * 6e-8 = 1.9e-3."""
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    from rhoguide.learning.measured import baseline_sequence
    from rhoguide.learning.spec import model_inputs
    from rhoguide.learning.uncertainty import spread_extra_sequence

    r = CliRunner().invoke(app, ["export", "--model", str(DEFAULT_CHECKPOINT), "--format",
                                 "onnx", "--out", str(tmp_path / "m.onnx")])
    assert r.exit_code == 0, r.output
    arrays = load_npz(DEFAULT_EXPORT)
    cfg, ref = arrays.config, arrays.reference
    stepper = NumpyLSTMStepper(arrays, dtype=np.float64)
    n, t_max = features.shape[:2]
    stepper.reset(n)
    eta, ls = [], []
    for t in range(t_max):
        eta.append(stepper.step(features[:, t]).copy())
        ls.append(stepper.log_sigma.copy())
    eta_np, ls_np = np.stack(eta, 1), np.stack(ls, 1)

    sess = ort.InferenceSession(str(tmp_path / "m.onnx"))
    x = model_inputs(features, cfg.inputs, ref)
    extra = spread_extra_sequence(features, ref)
    base = baseline_sequence(features, ref)
    zero = np.zeros((cfg.layers, n, cfg.hidden), np.float32)
    y, hn, cn, ls_seq = sess.run(None, {"x": x, "h0": zero, "c0": zero, "extra": extra})
    np.testing.assert_allclose(y + base, eta_np, rtol=0, atol=1e-6)
    np.testing.assert_allclose(ls_seq, ls_np, rtol=0, atol=2e-3)
    h, c, steps = zero, zero, []
    for t in range(t_max):
        yt, h, c, _ = sess.run(None, {"x": x[:, t : t + 1], "h0": h, "c0": c,
                                      "extra": extra[:, t : t + 1]})
        steps.append(yt[:, 0])
    np.testing.assert_allclose(np.stack(steps, 1) + base, eta_np, rtol=0, atol=1e-6)
    # the final state of a sequence is the state of the last step (float32 LSTM both ways)
    np.testing.assert_allclose(h, hn, rtol=0, atol=1e-6)
    import onnx

    meta = {p.key: p.value for p in onnx.load(str(tmp_path / "m.onnx")).metadata_props}
    doc = json.loads(meta["rhoguide"])
    assert doc["model_config"]["inputs"] == "deviation"
    np.testing.assert_array_equal(doc["reference"], ref)
    np.testing.assert_array_equal(doc["spread_q95"], arrays.state["spread_q95"])


def test_onnx_without_the_package_is_a_message(tmp_path, monkeypatch):
    import builtins

    real = builtins.__import__

    def no_onnx(name, *args, **kwargs):
        if name == "onnx":
            raise ImportError("no onnx here")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_onnx)
    r = CliRunner().invoke(app, ["export", "--model", str(DEFAULT_CHECKPOINT), "--format",
                                 "onnx", "--out", str(tmp_path / "m.onnx")])
    assert r.exit_code == 2 and "rhoguide[onnx]" in r.output, r.output


def test_load_checkpoint_reads_an_export(features):
    """The torch side (evaluate, generalize, calibrate) takes an npz too: the same network,
    so the same float32 forward to the bit."""
    from rhoguide.learning.model import load_checkpoint

    m_pt, meta_pt = load_checkpoint(DEFAULT_CHECKPOINT)
    m_npz, meta_npz = load_checkpoint(DEFAULT_EXPORT)
    assert meta_npz["model_config"] == meta_pt["model_config"]
    assert meta_npz["spread_calibration"] == meta_pt["spread_calibration"]
    np.testing.assert_array_equal(m_npz.predict(features), m_pt.predict(features))


def test_onnx_of_a_plain_model(features, tmp_path):
    """The paper's formulation (measured inputs, no baseline, no spread head): a graph of
    three inputs and three outputs whose y is the profile itself (tolerance as above)."""
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    import torch

    from rhoguide.learning.model import DensityLSTM, save_checkpoint
    from rhoguide.learning.onnx_export import export_onnx

    torch.manual_seed(0)
    model = DensityLSTM(hidden=8, layers=2)
    ds = synthetic_cases(n_case=16, n_step=40, seed=4)
    model.fit_normalisation(ds["features"].values, ds["length"].values,
                            np.full((16, 39), 0.3))
    path = export_onnx(save_checkpoint(tmp_path / "plain.pt", model), tmp_path / "plain.onnx")
    sess = ort.InferenceSession(str(path))
    assert [i.name for i in sess.get_inputs()] == ["x", "h0", "c0"]
    assert [o.name for o in sess.get_outputs()] == ["y", "hn", "cn"]
    zero = np.zeros((2, features.shape[0], 8), np.float32)
    y, _, _ = sess.run(None, {"x": features, "h0": zero, "c0": zero})
    stepper = NumpyLSTMStepper(model, dtype=np.float64)
    stepper.reset(features.shape[0])
    eta = np.stack([stepper.step(features[:, t]).copy() for t in range(features.shape[1])], 1)
    np.testing.assert_allclose(y, eta, rtol=0, atol=1e-6)


def test_stepper_blocks_make_a_case_independent_of_its_chunk():
    """A chunk is stepped in blocks of ``BLOCK_ROWS`` cases, each block (or its active rows)
    one set of matrix products, so that a case flies bit for bit alike in any chunk whose
    size is a multiple of 50: 130 rows with cases dropping out at random steps must give
    exactly what three separate steppers of 50, 50 and 30 rows give (exact equality: the
    point is that no BLAS rounding depends on the rows beside a case)."""
    from rhoguide.learning.inference import BLOCK_ROWS

    assert BLOCK_ROWS == 50
    arrays = load_npz(DEFAULT_EXPORT)
    ds = synthetic_cases(n_case=130, n_step=25, seed=5)
    x = np.asarray(ds["features"].values, dtype=np.float64)
    rng = np.random.default_rng(0)
    stop = rng.integers(5, 25, size=130)  # the step at which each case stops advancing
    whole = NumpyLSTMStepper(arrays)
    whole.reset(130)
    parts = [NumpyLSTMStepper(arrays) for _ in range(3)]
    blocks = [slice(0, 50), slice(50, 100), slice(100, 130)]
    for p, b in zip(parts, blocks, strict=True):
        p.reset(b.stop - b.start)
    for t in range(x.shape[1]):
        active = t < stop
        whole.step(x[:, t], active)
        for p, b in zip(parts, blocks, strict=True):
            p.step(x[b, t], active[b])
    np.testing.assert_array_equal(whole.eta, np.concatenate([p.eta for p in parts]))
    if whole.log_sigma is not None:
        np.testing.assert_array_equal(whole.log_sigma,
                                      np.concatenate([p.log_sigma for p in parts]))
