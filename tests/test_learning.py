"""rhoguide.learning: data sets, DensityLSTM, training, streaming inference, estimator, CLI.

All on small synthetic data in the campaign ``--save-dataset`` schema
(``rhoguide.learning.dataset.synthetic_cases``); the whole file runs in well under a minute
on 2 cores.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from rhoguide.constants import R_MARS
from rhoguide.learning.batching import prepare_split
from rhoguide.learning.dataset import (
    TARGET_ALTITUDES_M,
    build_dataset,
    extrapolate_below,
    open_dataset,
    pseudodensity,
    save_dataset,
    split,
    synthetic_cases,
)
from rhoguide.learning.inference import NumpyLSTMStepper, TorchLSTMStepper
from rhoguide.learning.losses import sequence_loss
from rhoguide.learning.model import DensityLSTM, load_checkpoint, save_checkpoint
from rhoguide.learning.train import TrainConfig, train

# A tiny network and schedule: the properties tested (determinism, resume, masking, loss going
# down) do not depend on size.
TINY = TrainConfig(epochs=3, batch_size=16, hidden=16, layers=2, dropout=0.2, n_train=64,
                   n_val=16, seed=7, device="cpu")


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    # tiny networks: a second intra-op thread only adds synchronisation, and on a loaded
    # 2-core machine its spin-waits made these tests 20x slower
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def cases():
    return synthetic_cases(n_case=96, n_step=60, seed=0)


@pytest.fixture(scope="module")
def ds(cases):
    return build_dataset(cases)


def _model(ds, hidden=16, layers=2, seed=0, inputs="measured", baseline="none") -> DensityLSTM:
    torch.manual_seed(seed)
    m = DensityLSTM(hidden=hidden, layers=layers, inputs=inputs, baseline=baseline)
    m.fit_normalisation(ds["features"].values, ds["length"].values, ds["eta"].values)
    return m.eval()


# -- data sets ------------------------------------------------------------------------------------
def test_targets_and_extrapolation(cases, ds):
    assert TARGET_ALTITUDES_M.size == 39
    assert TARGET_ALTITUDES_M[0] == 4e3 and TARGET_ALTITUDES_M[-1] == 80e3
    eta_true = pseudodensity(cases["truth_density"].values)
    hmin = cases["min_altitude_m"].values
    above = TARGET_ALTITUDES_M[None, :] >= hmin[:, None]
    # at and above the lowest altitude flown the targets are the truth exactly
    np.testing.assert_array_equal(ds["eta"].values[above], eta_true[above])
    # below: on the line through the two lowest flown grid points (exact arithmetic, 1e-12)
    k = int(np.argmax(hmin))
    j0 = int(np.searchsorted(TARGET_ALTITUDES_M, hmin[k]))
    e = ds["eta"].values[k]
    slope = (e[j0 + 1] - e[j0]) / 2e3
    np.testing.assert_allclose(e[:j0], e[j0] + slope * (TARGET_ALTITUDES_M[:j0]
                                                        - TARGET_ALTITUDES_M[j0]), atol=1e-12)
    # a NaN min altitude leaves the row alone
    out = extrapolate_below(eta_true[:2], np.array([np.nan, 0.0]))
    np.testing.assert_array_equal(out, eta_true[:2])


def test_noise_seeded_and_padding_kept(cases):
    a = build_dataset(cases, noise=True, seed=3)
    b = build_dataset(cases, noise=True, seed=3)
    c = build_dataset(cases, noise=False)
    np.testing.assert_array_equal(a["features"].values, b["features"].values)
    valid = np.arange(60)[None, :] < cases["length"].values[:, None]
    assert np.isnan(a["features"].values[~valid]).all()
    d = a["features"].values[valid] - c["features"].values[valid]
    # radius noise is 5 m 3-sigma: the sample std over ~5000 draws is within 10 % of 5/3 m
    assert abs(d[:, 0].std() - 5.0 / 3.0) < 0.17
    cfg = json.loads(a.attrs["config"])
    assert cfg["noise"] and cfg["seed"] == 3 and "rhoguide_version" in a.attrs


def test_save_open_and_split(ds, tmp_path):
    pytest.importorskip("h5py")  # h5netcdf's writer backend
    p = save_dataset(ds, tmp_path / "d" / "ds.nc")
    back = open_dataset(p)
    np.testing.assert_array_equal(back["eta"].values, ds["eta"].values)
    np.testing.assert_array_equal(back["features"].values, ds["features"].values)
    assert back.attrs["dataset_id"] == ds.attrs["dataset_id"]
    assert not list(p.parent.glob("*.tmp"))
    tr, va, te = split(ds, 50, 20, None, seed=1)
    tr2, _, _ = split(ds, 50, 20, None, seed=1)
    ids = [set(x["case_index"].values.tolist()) for x in (tr, va, te)]
    assert (len(ids[0]), len(ids[1]), len(ids[2])) == (50, 20, 26)
    assert not (ids[0] & ids[1]) and not (ids[0] & ids[2]) and not (ids[1] & ids[2])
    np.testing.assert_array_equal(tr["case_index"].values, tr2["case_index"].values)
    with pytest.raises(ValueError):
        split(ds, 90, 20)


# -- model, checkpoint ----------------------------------------------------------------------------
@pytest.mark.parametrize(("inputs", "baseline"), [("measured", "none"), ("deviation", "none"),
                                                  ("measured", "measured")])
def test_checkpoint_round_trip_in_fresh_process(ds, tmp_path, inputs, baseline):
    m = _model(ds, inputs=inputs, baseline=baseline)
    x = ds["features"].values[:4]
    ref = m.predict(x)
    path = save_checkpoint(tmp_path / "m.pt", m, {"note": "t"}, epoch=5,
                           history={"train_loss": [1.0, 0.5]})
    np.save(tmp_path / "x.npy", x)
    code = (
        "import sys, numpy as np\n"
        "from rhoguide.learning.model import load_checkpoint\n"
        "m, meta = load_checkpoint(sys.argv[1])\n"
        "assert meta['epoch'] == 5 and meta['history']['train_loss'] == [1.0, 0.5]\n"
        "assert meta['training_config'] == {'note': 't'} and meta['torch_version']\n"
        "np.save(sys.argv[3], m.predict(np.load(sys.argv[2])))\n"
    )
    subprocess.run([sys.executable, "-c", code, str(path), str(tmp_path / "x.npy"),
                    str(tmp_path / "y.npy")], check=True, timeout=60)
    got = np.load(tmp_path / "y.npy")
    # same weights, same float32 kernels on the same machine: identical in practice; 1e-6
    # leaves room for thread-count-dependent summation order in a fresh process
    valid = np.isfinite(ref)
    np.testing.assert_allclose(got[valid], ref[valid], rtol=0, atol=1e-6)
    m2, _ = load_checkpoint(path)
    for k, v in m.state_dict().items():
        assert torch.equal(v, m2.state_dict()[k]), k


def test_deviation_input_removes_the_altitude_trend(ds):
    from rhoguide.learning.measured import density_deviation, measured_log_density

    m = _model(ds, inputs="deviation")
    assert m.config.n_inputs == 11 and m.lstms[0].input_size == 11
    x, lengths = ds["features"].values, ds["length"].values
    valid = np.arange(x.shape[1])[None, :] < lengths[:, None]
    d = density_deviation(x, m.reference.numpy())[valid]
    raw = measured_log_density(x)[valid]
    # the measured log density spans decades over the flight; its deviation from the fitted
    # trend is the case-to-case signal only: at least 5x less spread, and centred (the trend
    # is the bin mean, so the mean deviation is the linear-interpolation residual only)
    assert np.std(d) < 0.2 * np.std(raw)
    assert abs(np.mean(d)) < 0.1 * np.std(d)
    with pytest.raises(ValueError, match="inputs"):
        DensityLSTM(inputs="nope")


def test_measured_baseline_interpolates_behind_and_decays_ahead():
    """The baseline on a profile whose log density is linear in altitude: exact behind the
    vehicle (linear interpolation of a linear function), the decayed deviation ahead."""
    from rhoguide.atmosphere import CORRELATION_LENGTH
    from rhoguide.learning.measured import (
        P02_LIMIT,
        REFERENCE_COUNT,
        REFERENCE_DH_M,
        REFERENCE_H0_M,
        MeasuredBaseline,
        baseline_sequence,
        log_density_to_eta,
    )
    from rhoguide.sensors import FEATURES

    def lrho(h):
        return -1.7 - h / 11.1e3

    grid_h = REFERENCE_H0_M + REFERENCE_DH_M * np.arange(REFERENCE_COUNT)
    offset = 0.07  # the case is 0.07 decade denser than the reference everywhere
    reference = lrho(grid_h) - offset
    # descent 100 -> 10 km in 1.7 km steps with a loft (up 5 km) in the middle
    h = np.concatenate([np.arange(100e3, 50e3, -1.7e3), np.arange(50e3, 55e3, 1.0e3),
                        np.arange(55e3, 10e3, -1.7e3)])
    v = 5.2e3
    x = np.full((1, h.size, len(FEATURES)), 0.0)
    x[0, :, FEATURES.index("r")] = R_MARS + h
    x[0, :, FEATURES.index("V")] = v
    x[0, :, FEATURES.index("log10_p02")] = lrho(h) + 2 * np.log10(v) + np.log10(P02_LIMIT)
    b = MeasuredBaseline(reference)
    b.reset(1)
    # no measurement yet: the reference trend
    np.testing.assert_allclose(b.current()[0], lrho(TARGET_ALTITUDES_M) - offset, atol=1e-12)
    for t in range(h.size):
        out = b.step(x[:, t])[0]
        flown = TARGET_ALTITUDES_M >= (h[: t + 1].min() if t else np.inf)
        # behind: exact to rounding (1e-12 decades on values ~ -8)
        np.testing.assert_allclose(out[flown], lrho(TARGET_ALTITUDES_M[flown]), atol=1e-12)
        ahead = TARGET_ALTITUDES_M < h[: t + 1].min()
        decay = np.exp(-np.abs(h[t] - TARGET_ALTITUDES_M[ahead]) / CORRELATION_LENGTH)
        np.testing.assert_allclose(
            out[ahead], lrho(TARGET_ALTITUDES_M[ahead]) - offset + offset * decay, atol=1e-12)
    # inactive and NaN rows hold their state; the full-sequence form is the same step
    held = b.current().copy()
    np.testing.assert_array_equal(b.step(np.full_like(x[:, 0], np.nan)), held)
    np.testing.assert_array_equal(b.step(x[:, 3], active=np.array([False])), held)
    seq = baseline_sequence(x, reference)
    np.testing.assert_allclose(seq[0, -1], log_density_to_eta(held[0]), rtol=0, atol=0)


def test_baseline_model_outputs_baseline_plus_correction(ds):
    m = _model(ds, inputs="deviation", baseline="measured")
    x = ds["features"].values[:5]
    base = m.baseline_eta(x)
    with torch.no_grad():
        corr = m.denormalise_targets(m.normalised_forward(m.normalise_features(x))).numpy()
    np.testing.assert_allclose(m.predict(x), base + corr, rtol=0, atol=1e-12)
    # the correction targets are centred per altitude on the training split (z-score)
    y = m.training_targets(ds["features"].values, ds["eta"].values).numpy()
    valid = np.arange(y.shape[1])[None, :] < ds["length"].values[:, None]
    assert np.all(np.abs(y[valid].mean(axis=0)) < 1e-4)
    with pytest.raises(ValueError, match="baseline"):
        DensityLSTM(baseline="nope")


def test_checkpoint_without_inputs_field_loads_as_measured(ds, tmp_path):
    """Checkpoints written before ``ModelConfig.inputs`` existed load as the paper's inputs."""
    m = _model(ds)
    path = save_checkpoint(tmp_path / "old.pt", m)
    obj = torch.load(path, weights_only=True)
    del obj["model_config"]["inputs"]
    torch.save(obj, path)
    m2, _ = load_checkpoint(path)
    assert m2.config.inputs == "measured"
    x = ds["features"].values[:2]
    np.testing.assert_array_equal(m2.predict(x), m.predict(x))


# -- streaming inference --------------------------------------------------------------------------
@pytest.mark.parametrize(("dtype", "inputs", "baseline"), [
    (np.float64, "measured", "none"), (np.float32, "measured", "none"),
    (np.float32, "deviation", "none"), (np.float32, "deviation", "measured"),
])
def test_numpy_stepper_matches_full_sequence(ds, dtype, inputs, baseline):
    # The reference is torch's float32 full-sequence forward, so either NumPy precision
    # differs by float32 rounding only: measured <= 2e-7 in eta (eta ~ 1.5) over 300 steps for
    # the trained quick model (docs/design.md s.5: 3e-6). 1e-5 (the required match) is a 50x margin.
    tol = 1e-5
    m = _model(ds, hidden=32, inputs=inputs, baseline=baseline)
    n = 6
    x = ds["features"].values[:n]
    lengths = ds["length"].values[:n]
    full = m.predict(x, lengths)  # (n, T, 39), NaN past each length
    for stepper in (NumpyLSTMStepper(m, dtype=dtype), TorchLSTMStepper(m)):
        stepper.reset(n)
        got = np.full_like(full, np.nan)
        for t in range(x.shape[1]):
            active = t < lengths
            eta = stepper.step(np.nan_to_num(x[:, t]), active)
            got[active, t] = eta[active]
            if t > 0:  # rows out of flight keep their last output
                done = ~active & (t - 1 < lengths)
                np.testing.assert_array_equal(eta[done], got[done, t - 1])
        ok = np.isfinite(full)
        np.testing.assert_allclose(got[ok], full[ok], rtol=0, atol=tol)


# -- training -------------------------------------------------------------------------------------
def test_masking_ignores_padded_steps(ds):
    m = _model(ds)
    data = prepare_split(m, ds.isel(case=slice(0, 8)), torch.device("cpu"))
    t_max = int(data.lengths.max())
    x = data.x[:, :t_max].clone()
    pad = torch.arange(t_max)[None, :] >= data.lengths[:, None]
    assert pad.any()

    def loss_of(inp: torch.Tensor) -> float:
        with torch.no_grad():
            return float(sequence_loss(m.normalised_forward(inp), data.y, data.lengths))

    x2 = x.clone()
    x2[pad] = torch.randn(int(pad.sum()), x.shape[2]) * 1e3
    # causal network: valid outputs do not see padded inputs; bit-identical expected
    assert loss_of(x) == loss_of(x2)
    # and changing a valid step does change it
    x3 = x.clone()
    x3[0, 0] += 1.0
    assert loss_of(x3) != loss_of(x)


def test_training_reproducible_and_resume_exact(ds, tmp_path):
    a = train(ds, TINY, tmp_path / "a", progress=False)
    b = train(ds, TINY, tmp_path / "b", progress=False)
    # fixed seed on CPU, deterministic algorithms: bit-identical losses
    assert a.history["train_loss"] == b.history["train_loss"]
    assert a.history["val_loss"] == b.history["val_loss"]
    train(ds, replace(TINY, epochs=1), tmp_path / "c", progress=False)
    c = train(ds, TINY, tmp_path / "c", resume=True, progress=False)
    assert c.history["epoch"] == [1, 2, 3]
    # model, optimizer, scheduler and RNG states restored: the same numbers as uninterrupted
    assert c.history["train_loss"] == a.history["train_loss"]
    assert c.history["val_loss"] == a.history["val_loss"]
    for p in ("last.pt", "best.pt", "history.json", "loss.png"):
        assert (tmp_path / "a" / p).exists(), p
    _, meta = load_checkpoint(a.best_checkpoint)
    assert meta["split"]["test_case_index"] and meta["training_config"]["hidden"] == 16


def test_resume_from_checkpoint_older_than_new_model_fields(ds, tmp_path):
    """A last.pt written before ``inputs``/``baseline`` existed resumes (defaults fill them);
    a real mismatch is still refused with both configs named."""
    train(ds, replace(TINY, epochs=1), tmp_path, progress=False)
    obj = torch.load(tmp_path / "last.pt", weights_only=False)
    for k in ("inputs", "baseline"):
        del obj["model_config"][k]
    torch.save(obj, tmp_path / "last.pt")
    r = train(ds, replace(TINY, epochs=2), tmp_path, resume=True, progress=False)
    assert r.history["epoch"] == [1, 2]
    with pytest.raises(ValueError, match="config asks"):
        train(ds, replace(TINY, epochs=3, baseline="measured"), tmp_path, resume=True,
              progress=False)


def test_short_training_reduces_loss(ds, tmp_path):
    cfg = replace(TINY, epochs=30, batch_size=8, hidden=32, lr0=1e-2, dropout=0.0, n_train=80,
                  n_val=16)
    r = train(ds, cfg, tmp_path, progress=False)
    # normalised targets start at loss ~1 (unit variance). The synthetic profiles are a
    # 2-parameter family; this run was measured to reach 0.26 from 1.12 (1.5 s), so requiring
    # less than half the first epoch's loss (and < 0.5 absolute) leaves a 2x margin.
    assert r.history["val_loss"][-1] < 0.5 * r.history["val_loss"][0]
    assert r.history["val_loss"][-1] < 0.5
    assert r.history["train_loss"][-1] < 0.5 * r.history["train_loss"][0]


def test_information_weighting(ds, tmp_path):
    from rhoguide.learning.losses import LOSS_WEIGHT_FLOOR, loss_weights

    assert loss_weights(ds, "uniform") is None
    w = loss_weights(ds)
    n, t_max = ds.sizes["case"], ds.sizes["step"]
    assert w.shape == (n, t_max, 39) and np.isfinite(w).all()
    # weights 1 / (v + floor): between 1 / (1 + floor) (nothing known) and 1 / floor
    assert w.min() >= 1.0 / (1.0 + LOSS_WEIGHT_FLOOR) - 1e-6
    assert w.max() <= 1.0 / LOSS_WEIGHT_FLOOR + 1e-3
    # at the last step a target the vehicle flew past weighs more than one still ahead
    i = 0
    last = int(ds["length"].values[i]) - 1
    alt = ds["features"].values[i, last, 0] - R_MARS
    above = TARGET_ALTITUDES_M > alt + 2e3
    if above.any() and (~above).any():
        assert w[i, last, above].mean() > w[i, last, ~above].mean()
    # unit weights give the unweighted loss
    m = _model(ds)
    data = prepare_split(m, ds.isel(case=slice(0, 8)), torch.device("cpu"))
    with torch.no_grad():
        pred = m.normalised_forward(data.x)
        ones = torch.ones(pred.shape)
        a = float(sequence_loss(pred, data.y, data.lengths))
        b = float(sequence_loss(pred, data.y, data.lengths, ones))
    assert a == pytest.approx(b, rel=1e-6)
    r = train(ds, replace(TINY, loss_weighting="information"), tmp_path, progress=False)
    assert np.isfinite(r.history["val_loss"]).all()
    with pytest.raises(ValueError, match="loss_weighting"):
        TrainConfig(loss_weighting="nope")


# -- estimator, evaluation, CLI -------------------------------------------------------------------
def test_estimator_density(ds):
    from rhoguide.atmosphere.base import ONBOARD_GRID
    from rhoguide.estimators import make_estimator
    from rhoguide.estimators.base import EstimatorContext
    from rhoguide.learning.estimator import LSTMEstimator, eta_to_log_density

    m = _model(ds)
    est = LSTMEstimator(model=m)
    assert est.name == "lstm"
    n = 5
    est.reset(n, EstimatorContext(vehicle=None))  # type: ignore[arg-type]
    x = ds["features"].values[:n]
    for t in range(20):
        active = np.arange(n) != 2 if t >= 10 else np.ones(n, bool)
        est.update(x[:, t], active)
    d = est.density()
    assert d.grid == ONBOARD_GRID and d.log_density.shape == (n, ONBOARD_GRID.count)
    rho = np.exp(d.log_density)
    assert np.isfinite(rho).all() and (rho > 0).all()
    # monotone-ish: density falls with altitude across the grid (allowing small wiggles from
    # an untrained network) and strictly over 10 km spans
    assert (np.diff(d.log_density, axis=1) < 0).mean() > 0.9
    assert (d.log_density[:, ::20][:, 1:] < d.log_density[:, ::20][:, :-1]).all()
    # on the target altitudes it reproduces 10^(-eta^2); above 80 km log-linear
    g = ONBOARD_GRID.values
    j = np.searchsorted(g, TARGET_ALTITUDES_M)
    np.testing.assert_allclose(d.log_density[:, j], -(est.eta**2) * np.log(10), rtol=1e-12)
    top = d.log_density[:, g >= 80e3]
    np.testing.assert_allclose(np.diff(top, 2, axis=1), 0.0, atol=1e-9)
    np.testing.assert_allclose(eta_to_log_density(est.eta), d.log_density)
    assert d.lift_scale.shape == (n,) and (d.drag_scale == 1).all()
    with pytest.raises(FileNotFoundError, match="checkpoint"):
        LSTMEstimator(checkpoint="/nonexistent/x.pt")
    assert isinstance(make_estimator("lstm", model=m), LSTMEstimator)


def test_estimator_from_checkpoint_path(ds, tmp_path):
    from rhoguide.estimators import make_estimator
    from rhoguide.learning.estimator import LSTMEstimator

    m = _model(ds)
    p = save_checkpoint(tmp_path / "m.pt", m)
    # ``rhoguide campaign --model`` passes ``path=``
    a = make_estimator("lstm", path=str(p))
    b = LSTMEstimator(p, backend="torch")
    assert isinstance(a, LSTMEstimator) and a.checkpoint == p
    x = ds["features"].values[:3]
    for est in (a, b):
        est.reset(3, None)  # type: ignore[arg-type]
        for t in range(15):
            est.update(x[:, t], np.ones(3, bool))
    # float32 NumPy vs torch step: float32 rounding only (see the stepper test)
    np.testing.assert_allclose(a.density().log_density, b.density().log_density, atol=1e-4)


def test_evaluate_density(ds, tmp_path):
    from rhoguide.learning.evaluate import evaluate_density

    m = _model(ds)
    # synthetic data record no perturbation scale: give the bound one
    ev = evaluate_density(m, ds, cases=np.arange(20), out_dir=tmp_path, irreducible_samples=500,
                          rpscale=2.0)
    assert ev.error_pct.shape == (ds.sizes["step"], 39)
    assert ev.at_guidance_start_pct.shape == (39,) and np.isfinite(ev.at_end_pct).all()
    assert (ev.count[0] == 20) and ev.figure is not None and ev.figure.exists()
    d = json.loads(ev.to_json())
    assert len(d["at_guidance_start_pct"]) == 39
    # The bound: the ideal predictor fed the same 1 Hz samples. Above the vehicle it keeps the
    # bridge error between samples (> 0 at 80 km); with the continuous profile above
    # (ideal_relative_error) it would be 0 there. Far below, both are the prior's error.
    assert ev.irreducible_pct is not None and ev.irreducible_step_pct is not None
    assert ev.irreducible_step_pct.shape == ev.error_pct.shape
    assert (ev.irreducible_pct > 0).all() and ev.irreducible_pct[0] > 1.0
    cont = np.array(d["irreducible_continuous_at_guidance_start_pct"])
    assert cont[-1] == 0.0
    # 500 MC draws per table entry: ~5 % relative noise on either bound, hence the 0.85
    assert (ev.irreducible_pct >= 0.85 * cont).all()
    ratio = np.array(d["ratio_to_irreducible_at_guidance_start"])
    np.testing.assert_allclose(ratio, ev.at_guidance_start_pct / ev.irreducible_pct, rtol=1e-5)
    assert d["max_ratio_to_irreducible_at_guidance_start"] == pytest.approx(ratio.max(), 1e-5)
    for k in ("reconstruction_at_guidance_start_pct", "prediction_at_guidance_start_pct",
              "irreducible_reconstruction_at_guidance_start_pct"):
        assert np.isfinite(d[k]) and d[k] > 0
    # synthetic cases are not the built-in model under uniform dispersions: no Bayes bound
    # (the reproduce test covers it on a real campaign)
    from rhoguide.learning.evaluate import dispersion_prior

    assert dispersion_prior(ds) is None and "bayes_at_guidance_start_pct" not in d


def test_cli_dataset_train_evaluate(cases, tmp_path):
    pytest.importorskip("h5py")
    from typer.testing import CliRunner

    from rhoguide.cli import app

    camp = tmp_path / "camp"
    camp.mkdir()
    cases.to_netcdf(camp / "cases.nc", engine="h5netcdf")
    run = CliRunner().invoke
    r = run(app, ["dataset", "--from-campaign", str(camp), "--noise"])
    assert r.exit_code == 0, r.output
    dpath = camp / "dataset_noise.nc"
    r = run(app, ["train", "--dataset", str(dpath), "--epochs", "1", "--n-train", "48",
                  "--n-val", "16", "--device", "cpu", "--out", str(tmp_path / "run"),
                  "--inputs", "deviation", "--loss-weighting", "information",
                  "--baseline", "measured", "--json"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.output.strip().splitlines()[-1])
    assert res["epochs"] == 1 and res["best_epoch"] == 1
    assert res["best_checkpoint"] == str(tmp_path / "run" / "best.pt")
    _, meta = load_checkpoint(tmp_path / "run" / "best.pt")
    assert meta["model_config"]["inputs"] == "deviation"
    assert meta["model_config"]["baseline"] == "measured"
    assert meta["training_config"]["loss_weighting"] == "information"
    # --patience and --threads reach the run: recorded in the checkpoint and the environment
    r = run(app, ["train", "--dataset", str(dpath), "--epochs", "3", "--n-train", "48",
                  "--n-val", "16", "--device", "cpu", "--out", str(tmp_path / "run2"),
                  "--patience", "1", "--threads", "1", "--json"])
    assert r.exit_code == 0, r.output
    _, meta = load_checkpoint(tmp_path / "run2" / "last.pt")
    assert meta["training_config"]["patience"] == 1
    assert meta["training_config"]["num_threads"] == 1
    env = json.loads((tmp_path / "run2" / "environment.json").read_text())
    assert env["torch_threads"] == 1
    r = run(app, ["train", "--dataset", str(dpath), "--patience", "0", "--out",
                  str(tmp_path / "run3")])
    assert r.exit_code == 2 and "patience" in r.output and "Traceback" not in r.output
    r = run(app, ["train", "--dataset", str(dpath), "--inputs", "raw"])
    assert r.exit_code == 2 and "--inputs" in r.output
    r = run(app, ["train", "--dataset", str(dpath), "--baseline", "profile"])
    assert r.exit_code == 2 and "--baseline" in r.output and "measured" in r.output
    r = run(app, ["evaluate-density", "--model", str(tmp_path / "run" / "best.pt"),
                  "--dataset", str(dpath), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output.strip().splitlines()[-1])
    assert d["subset"] == "test" and d["n_cases"] == 96 - 48 - 16
    r = run(app, ["evaluate-density", "--model", str(tmp_path / "run" / "best.pt"),
                  "--dataset", str(dpath)])
    assert r.exit_code == 0, r.output
    assert "ratio" in r.output and len(r.output.splitlines()) >= 39 + 2
    r = run(app, ["train", "--dataset", str(dpath), "--preset", "nope"])
    assert r.exit_code == 2


def test_cli_help_does_not_import_torch():
    code = ("import sys; from rhoguide.cli import app; "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.strip() == "False"


def test_paths_are_in_package():
    from rhoguide.learning.estimator import DEFAULT_CHECKPOINT

    assert DEFAULT_CHECKPOINT.name == "lstm_quick.pt"
    assert DEFAULT_CHECKPOINT.parent == Path(__file__).resolve().parents[1] / "src" / \
        "rhoguide" / "data"
