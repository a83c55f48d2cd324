"""Campaign: reproducible draws, atomic shards, resume, executors agree, CLI end to end.

The storage / executor / resume tests run a *fake* chunk function (module level, so worker
processes can import it) that derives per-case outputs from the drawn parameters only and
leaves one marker file per call, so the tests can count how often each chunk really ran.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from rhoguide.campaign import (
    CampaignConfig,
    DispersionSpec,
    chunk_tasks,
    draw,
    finished_chunks,
    params_dataset,
    parse_dispersions,
    run_campaign,
    storage,
)
from rhoguide.errors import ConfigError

FAKE_STATUS = {"flag_values": np.array([0, 1], dtype=np.int8), "flag_meanings": "landed crashed"}


def fake_chunk(task) -> xr.Dataset:
    """Deterministic stand-in for ``run_chunk``: outputs are functions of the drawn params."""
    opts = task.config.estimator_options
    marker = Path(opts["marker_dir"])
    marker.mkdir(parents=True, exist_ok=True)
    (marker / f"chunk-{task.chunk:05d}-{uuid.uuid4().hex}").touch()
    # a slow chunk for the interrupt test; from the environment, not the config, so that the
    # resumed run (same config) is fast
    time.sleep(float(os.environ.get("RHOGUIDE_TEST_CHUNK_SLEEP", "0")))
    if task.chunk in opts.get("fail_chunks", ()):
        raise RuntimeError(f"injected failure in chunk {task.chunk}")
    params = task.params()
    ds = params_dataset(params)
    n = len(params)
    noise = np.array([np.random.default_rng(p.noise_seed).normal() for p in params])
    miss = 100.0 * np.array([p.dust for p in params]) + 10.0 * np.abs(noise)
    ds["status"] = ("case", np.array([p.case_index % 7 == 6 for p in params], dtype=np.int8))
    ds["status"].attrs.update(FAKE_STATUS)
    ds["range_to_go_m"] = ("case", miss * np.sign(noise))
    ds["crossrange_m"] = ("case", noise)
    ds["miss_m"] = ("case", miss)
    ds["final_altitude_m"] = ("case", np.full(n, 11e3))
    ds["final_speed_mps"] = ("case", 1214.0 + np.array([p.wave_offset for p in params]))
    ds["peak_load_g"] = ("case", np.full(n, 7.8))
    ds["guidance_calls"] = ("case", np.full(n, 70, dtype=np.int32))
    ds["reversals"] = ("case", np.full(n, 2, dtype=np.int32))
    ds["time_of_flight_s"] = ("case", np.full(n, 140.0))
    ds.attrs.update(config=task.config.to_json(), estimator=task.config.estimator)
    return ds


def _config(tmp_path: Path, cases: int = 23, chunk_size: int = 5, calls: str = "calls",
            **opts) -> CampaignConfig:
    return CampaignConfig(estimator="fake", cases=cases, chunk_size=chunk_size, seed=11,
                          estimator_options={"marker_dir": str(tmp_path / calls), **opts})


def _calls(tmp_path: Path, calls: str = "calls") -> list[int]:
    """Chunk index of every call of ``fake_chunk`` that wrote into ``tmp_path/calls``."""
    d = tmp_path / calls
    return sorted(int(p.name.split("-")[1]) for p in d.iterdir()) if d.exists() else []


# --------------------------------------------------------------------------- dispersions


def test_draws_reproducible_by_seed_and_index_and_independent_of_chunking(tmp_path):
    spec = parse_dispersions("paper")
    one_by_one = [draw(spec, 7, i) for i in range(40)]
    assert [draw(spec, 7, i) for i in range(40)] == one_by_one  # same (seed, index) -> same
    for chunk_size in (1, 3, 40):
        cfg = CampaignConfig(estimator="x", cases=40, chunk_size=chunk_size, seed=7)
        via_chunks = [p for t in chunk_tasks(cfg) for p in t.params()]
        assert via_chunks == one_by_one, f"chunk_size={chunk_size} changed the draws"
    assert draw(spec, 8, 0) != draw(spec, 7, 0)
    assert draw(spec, 7, 5) != draw(spec, 7, 6)
    # The draw touches no global RNG state.
    np.random.seed(0)  # noqa: NPY002 - checking the legacy global state is untouched
    a = np.random.random()  # noqa: NPY002
    np.random.seed(0)  # noqa: NPY002 - checking the legacy global state is untouched
    draw(spec, 7, 3)
    assert np.random.random() == a  # noqa: NPY002


def test_paper_ranges_and_presets():
    spec = parse_dispersions("paper")
    ps = [draw(spec, 0, i) for i in range(2000)]
    dust = np.array([p.dust for p in ps])
    wave = np.array([p.wave_offset for p in ps])
    seeds = np.array([p.atmosphere_seed for p in ps])
    assert dust.min() >= 0.1 and dust.max() <= 3.0
    assert wave.min() >= 1.5 and wave.max() <= 2.5
    assert seeds.min() >= 1 and seeds.max() <= 900_000_000
    assert {p.rpscale for p in ps} == {2.0}
    # 2000 uniform draws: the mean is within 4 standard errors of the centre
    # (sigma of U(a,b) is (b-a)/sqrt(12); SE = sigma/sqrt(2000)); fails by chance < 1e-4.
    assert abs(dust.mean() - 1.55) < 4 * 2.9 / np.sqrt(12 * 2000)
    assert abs(wave.mean() - 2.0) < 4 * 1.0 / np.sqrt(12 * 2000)
    nom = draw(parse_dispersions("clear"), 0, 5)
    assert (nom.dust, nom.wave_offset, nom.rpscale) == (0.1, 1.0, 0.0)
    # the former spelling still reads as the same atmosphere, under its own recorded name
    old = parse_dispersions("nominal")
    assert draw(old, 0, 5) == nom and old.name == "nominal"
    # noise seed does not depend on the spec
    assert nom.noise_seed == draw(spec, 0, 5).noise_seed
    g = draw(parse_dispersions("gram:/some/where"), 0, 5)
    assert g.profile_index == 5 and g.atmosphere_seed == -1


def test_uniform_spec_validated_and_round_trips():
    s = parse_dispersions("uniform:dust=0.5..1,wave=2,rpscale=1")
    assert s.dust == (0.5, 1.0) and s.wave_offset == (2.0, 2.0) and s.rpscale == 1.0
    assert parse_dispersions(s.name) == s
    assert DispersionSpec.uniform(dust=(0.5, 1.0), wave_offset=2.0, rpscale=1.0) == s
    for bad in ("uniform:dust=0..1", "uniform:rpscale=3", "uniform:dust=2..1", "uniform:foo=1",
                "bogus", "uniform:wave=a..b"):
        with pytest.raises(ConfigError):
            parse_dispersions(bad)


def test_truth_table_from_draw_is_reproducible():
    spec = parse_dispersions("paper")
    cfg = CampaignConfig(estimator="x", cases=1)
    lat, lon = cfg.mission.entry_latitude, cfg.mission.entry_longitude
    from rhoguide.campaign import truth_table

    a = truth_table(draw(spec, 3, 4), spec, lat, lon)
    b = truth_table(draw(spec, 3, 4), spec, lat, lon)
    c = truth_table(draw(spec, 3, 5), spec, lat, lon)
    np.testing.assert_array_equal(a.density, b.density)
    assert not np.array_equal(a.density, c.density)


def test_gram_spec_flies_profile_i(marsgram_dir):
    from rhoguide.atmosphere import load_marsgram
    from rhoguide.campaign import truth_table

    path = str(marsgram_dir / "LAT60N.txt.gz")
    spec = parse_dispersions(f"gram:{path}")
    profiles = load_marsgram(path)
    t = truth_table(draw(spec, 0, 1), spec, 0.0, 0.0)
    np.testing.assert_array_equal(t.density, profiles[1].density)
    with pytest.raises(ConfigError, match="profiles"):
        truth_table(draw(spec, 0, len(profiles)), spec, 0.0, 0.0)


# --------------------------------------------------------------------------- storage


def test_crashed_writer_leaves_no_partial_shard(tmp_path):
    """A writer killed mid-write (os._exit, no cleanup) leaves only a hidden .tmp file."""
    script = f"""
import os, numpy as np, xarray as xr
from pathlib import Path
from rhoguide.campaign import storage
out = Path({str(tmp_path)!r})
ds = xr.Dataset({{"case_index": ("case", np.arange(5))}})
with storage.atomic_path(storage.shard_path(out, 0)) as tmp:
    tmp.write_bytes(b"partial netCDF")
    os._exit(1)
"""
    rc = subprocess.run([sys.executable, "-c", script], check=False).returncode
    assert rc == 1
    assert finished_chunks(tmp_path) == set()
    assert not storage.shard_path(tmp_path, 0).exists()
    assert len(list((tmp_path / "shards").glob(".*.tmp"))) == 1
    assert storage.clean_temporary(tmp_path) == 1


def test_failed_write_cleans_up_and_existing_shard_is_not_overwritten(tmp_path, monkeypatch):
    ds = xr.Dataset({"case_index": ("case", np.arange(3))})

    def boom(f, **arrays):
        f.write(b"half")
        raise OSError("disk full")

    with monkeypatch.context() as m:
        m.setattr(np, "savez", boom)  # the shard writer's one call
        with pytest.raises(OSError):
            storage.write_shard(tmp_path, 0, ds)
    assert finished_chunks(tmp_path) == set()
    assert list((tmp_path / "shards").iterdir()) == []
    storage.write_shard(tmp_path, 0, ds)
    with pytest.raises(FileExistsError):
        storage.write_shard(tmp_path, 0, ds)


# --------------------------------------------------------------------------- resume


def test_resume_redoes_nothing_and_duplicates_nothing(tmp_path):
    out = tmp_path / "out"
    cfg = _config(tmp_path, fail_chunks=[3])  # chunks 0..4; chunk 3 fails the first time
    with pytest.raises(RuntimeError, match="chunk 3"):
        run_campaign(cfg, out, backend="serial", progress=False, chunk_fn=fake_chunk)
    assert finished_chunks(out) == {0, 1, 2}  # serial stops at the failure; shards kept
    assert _calls(tmp_path) == [0, 1, 2, 3]
    assert not (out / "cases.nc").exists()

    # An interrupted campaign (Ctrl-C during chunk 2), then resumed.
    out2 = tmp_path / "out2"
    cfg2 = _config(tmp_path, calls="calls2")
    with pytest.raises(KeyboardInterrupt, match="--resume"):
        run_campaign(cfg2, out2, backend="serial", progress=False,
                     chunk_fn=_interrupt_at_chunk_two)
    assert finished_chunks(out2) == {0, 1}
    assert _calls(tmp_path, "calls2") == [0, 1]
    res = run_campaign(cfg2, out2, backend="serial", progress=False, resume=True,
                       chunk_fn=fake_chunk)
    # every chunk ran exactly once over both runs: nothing redone, nothing duplicated
    assert _calls(tmp_path, "calls2") == [0, 1, 2, 3, 4]
    assert res.chunks_skipped == 2 and res.chunks_run == 3
    np.testing.assert_array_equal(res.dataset["case_index"].values, np.arange(23))
    # Resuming a finished campaign runs nothing and rewrites the same results.
    again = run_campaign(cfg2, out2, backend="serial", progress=False, resume=True,
                         chunk_fn=fake_chunk)
    assert _calls(tmp_path, "calls2") == [0, 1, 2, 3, 4]
    xr.testing.assert_identical(again.dataset.drop_attrs(), res.dataset.drop_attrs())
    # The resumed campaign equals an uninterrupted one.
    ref = run_campaign(_config(tmp_path, calls="calls3"), tmp_path / "ref", backend="serial",
                       progress=False, chunk_fn=fake_chunk)
    xr.testing.assert_equal(ref.dataset.drop_attrs(), res.dataset.drop_attrs())


def _interrupt_at_chunk_two(task):
    if task.chunk >= 2:
        raise KeyboardInterrupt
    return fake_chunk(task)


def test_resume_refuses_a_different_config(tmp_path):
    out = tmp_path / "out"
    run_campaign(_config(tmp_path, cases=6), out, backend="serial", progress=False,
                 chunk_fn=fake_chunk)
    changed = CampaignConfig(estimator="fake", cases=6, chunk_size=5, seed=12,
                             dispersions="nominal",
                             estimator_options={"marker_dir": str(tmp_path / "calls")})
    with pytest.raises(ConfigError, match=r"dispersions.*seed|seed.*dispersions") as e:
        run_campaign(changed, out, backend="serial", progress=False, resume=True,
                     chunk_fn=fake_chunk)
    assert "mission" not in str(e.value).split("(")[0]
    with pytest.raises(ConfigError, match="--resume"):  # a fresh run into a used directory
        run_campaign(_config(tmp_path, cases=6), out, backend="serial", progress=False,
                     chunk_fn=fake_chunk)
    with pytest.raises(ConfigError, match="holds no config"):
        run_campaign(_config(tmp_path, cases=6), tmp_path / "empty", backend="serial",
                     progress=False, resume=True, chunk_fn=fake_chunk)


def test_outputs_and_summary(tmp_path):
    res = run_campaign(_config(tmp_path, cases=14, chunk_size=4), tmp_path / "o",
                       backend="serial", progress=False, chunk_fn=fake_chunk)
    ds = xr.open_dataset(res.cases_path, engine="h5netcdf")
    np.testing.assert_array_equal(ds["case_index"].values, np.arange(14))
    assert json.loads(ds.attrs["config"])["cases"] == 14
    s = json.loads(res.summary_path.read_text())
    assert s["cases"] == 14 and s["status_counts"] == {"landed": 12, "crashed": 2}
    assert s["wall_s"] >= 0
    stored = json.loads(res.config_path.read_text())
    assert stored["seed"] == 11 and stored["chunk_size"] == 4
    assert sorted(p.name for p in (tmp_path / "o" / "shards").iterdir()) == [
        f"chunk-{i:05d}.npz" for i in range(4)]
    ds.close()


# --------------------------------------------------------------------------- executors


def _run_with(fn, tmp_path, tag, **kw):
    # progress on for one backend: exercise the bar (it goes to stderr)
    return run_campaign(_config(tmp_path, cases=17, chunk_size=4), tmp_path / tag,
                        chunk_fn=fn, **kw).dataset


def test_backends_give_identical_results(tmp_path):
    serial = _run_with(fake_chunk, tmp_path, "serial", backend="serial", progress=True)
    local = _run_with(fake_chunk, tmp_path, "local", backend="local", workers=2,
                      progress=False)
    dask = _run_with(fake_chunk, tmp_path, "dask", backend="dask", workers=2, progress=False)
    xr.testing.assert_identical(serial, local)
    xr.testing.assert_identical(serial, dask)
    assert _calls(tmp_path) == sorted(list(range(5)) * 3)  # each chunk once per backend


def test_interrupt_local_pool_keeps_shards_and_resumes(tmp_path):
    """SIGINT to a driver running 2 local workers: exit with the resume hint, keep finished
    shards, leave no partial shard; the resumed run flies only the missing chunks."""
    script = f"""
import sys
sys.path.insert(0, {str(Path(__file__).parent)!r})
from pathlib import Path
from test_campaign import _config, fake_chunk
from rhoguide.campaign import run_campaign, CampaignInterrupted
cfg = _config(Path({str(tmp_path)!r}), cases=40, chunk_size=2)
try:
    run_campaign(cfg, Path({str(tmp_path / "out")!r}), backend="local", workers=2,
                 progress=False, chunk_fn=fake_chunk)
except CampaignInterrupted as exc:
    print(exc)
    sys.exit(130)
"""
    env = {**os.environ, "RHOGUIDE_TEST_CHUNK_SLEEP": "0.25"}  # 20 chunks: >= 2 s of work
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                            env=env)
    out = tmp_path / "out"
    deadline = time.monotonic() + 30
    while len(finished_chunks(out)) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(2)  # SIGINT
    stdout, _ = proc.communicate(timeout=30)
    assert proc.returncode == 130, stdout
    assert "--resume" in stdout
    done = finished_chunks(out)
    assert 2 <= len(done) < 20
    res = run_campaign(_config(tmp_path, cases=40, chunk_size=2), out,
                       backend="serial", progress=False, resume=True, chunk_fn=fake_chunk)
    np.testing.assert_array_equal(res.dataset["case_index"].values, np.arange(40))
    calls = _calls(tmp_path)
    # finished chunks ran once; chunks cut short by the interrupt may have started twice,
    # but no chunk was *written* twice (write_shard refuses to overwrite)
    assert all(calls.count(c) == 1 for c in done)
    assert set(calls) == set(range(20))


def test_bad_executor_arguments(tmp_path):
    cfg = _config(tmp_path, cases=2)
    for kw, match in (({"backend": "gpu"}, "--backend"), ({"workers": 0}, "--workers"),
                      ({"backend": "local", "scheduler": "tcp://x:1"}, "--scheduler"),
                      ({"backend": "dask", "scheduler": "not an address"}, "--scheduler")):
        with pytest.raises(ConfigError, match=match):
            run_campaign(cfg, tmp_path / uuid.uuid4().hex, progress=False,
                         chunk_fn=fake_chunk, **kw)


def numba_chunk(task):
    """``fake_chunk`` after compiling a new numba function in the process that flies it, as a
    worker does whose cache lacks a specialisation (a fresh clone)."""
    from numba import njit

    @njit
    def plus_one(x):
        return x + 1.0

    assert plus_one(1.0) == 2.0
    return fake_chunk(task)


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_local_workers_can_compile(tmp_path, monkeypatch, method):
    """A worker that compiles (numba re-reads its environment then) flies its chunk under
    either start method: its NUMBA_NUM_THREADS and numba's config agree (a forked worker
    inherited the driver's config, read with the driver's own environment)."""
    from rhoguide.campaign.executors import START_METHOD_ENV

    monkeypatch.setenv(START_METHOD_ENV, method)
    monkeypatch.delenv("NUMBA_NUM_THREADS", raising=False)
    res = run_campaign(_config(tmp_path, cases=6, chunk_size=1), tmp_path / "out",
                       backend="local", workers=2, progress=False, chunk_fn=numba_chunk)
    np.testing.assert_array_equal(res.dataset["case_index"].values, np.arange(6))


def test_an_estimator_that_fails_is_reported_as_its_chunk(tmp_path):
    """A user's estimator that raises: the driver's warm flight before the workers fork
    swallows it, and the campaign fails with a chunk's ChunkFailed, as it did before
    the warm flight existed."""
    from rhoguide.campaign.executors import ChunkFailed
    from rhoguide.estimators import Estimator
    from rhoguide.estimators.registry import register

    class Broken(Estimator):
        name = "broken-for-test"

        def reset(self, n, context):
            raise ValueError("broken on purpose")

        def update(self, measurements, active):
            return None

        def density(self):
            raise AssertionError("never reached")

    register("broken-for-test", Broken)
    cfg = CampaignConfig(estimator="broken-for-test", cases=4, seed=1, chunk_size=1)
    with pytest.raises(ChunkFailed, match=r"chunk \d+ failed: ValueError: broken on purpose"):
        run_campaign(cfg, tmp_path / "out", backend="local", workers=2, progress=False)


def test_ctrl_c_during_the_warm_flight_is_an_interruption(tmp_path, monkeypatch):
    """A Ctrl-C while the driver flies its warm flight (before any worker or chunk; a cold
    numba cache compiles there for a minute) ends as every interruption does: with
    CampaignInterrupted and its resume hint, not a traceback."""
    from rhoguide.campaign.executors import START_METHOD_ENV, CampaignInterrupted, execute

    monkeypatch.setenv(START_METHOD_ENV, "fork")

    def warm() -> None:
        raise KeyboardInterrupt

    tasks = chunk_tasks(_config(tmp_path, cases=6, chunk_size=1))
    with pytest.raises(CampaignInterrupted, match="before any chunk .* --resume"):
        execute(tasks, fake_chunk, lambda t, ds: None, backend="local", workers=2,
                progress=False, resume_hint="rerun with --resume", warm=warm)


def test_a_bad_start_method_is_named(tmp_path, monkeypatch):
    """$RHOGUIDE_START_METHOD outside fork / spawn / forkserver: a ConfigError that names the
    variable and the allowed methods, before any work."""
    from rhoguide.campaign.executors import START_METHOD_ENV, start_method

    monkeypatch.setenv(START_METHOD_ENV, "threads")
    with pytest.raises(ConfigError, match=f"{START_METHOD_ENV}='threads' is not one of .*spawn"):
        run_campaign(_config(tmp_path, cases=8, chunk_size=1), tmp_path / "out",
                     backend="local", workers=2, progress=False, chunk_fn=fake_chunk)
    monkeypatch.setenv(START_METHOD_ENV, "spawn")
    assert start_method() == "spawn"
    monkeypatch.delenv(START_METHOD_ENV)
    assert start_method() == ("fork" if sys.platform.startswith("linux") else "spawn")


def test_config_validation():
    for kw in ({"cases": 0}, {"cases": -3}, {"chunk_size": 0}, {"seed": -1},
               {"gamma0": 0.5}, {"dispersions": "nope"}, {"estimator": ""}):
        with pytest.raises(ConfigError):
            CampaignConfig(**{"estimator": "x", "cases": 1, **kw})
    cfg = CampaignConfig(estimator="x", cases=1, gamma0=np.deg2rad(-15.5))
    assert cfg.to_dict()["mission"]["entry_flight_path_angle"] == pytest.approx(
        np.deg2rad(-15.5))
    assert CampaignConfig(estimator="x", cases=1, vehicle={"mass": 1e4}).vehicle.mass == 1e4
    with pytest.raises(ConfigError, match="allowed fields"):
        CampaignConfig(estimator="x", cases=1, vehicle={"bogus": 1})
    # the stored (resolved) config rebuilds the same campaign
    full = CampaignConfig(estimator="x", cases=3, seed=4, dispersions="uniform:dust=1..2",
                          gamma0=np.deg2rad(-15.5), noise=True, estimator_options={"a": 1})
    again = CampaignConfig.from_dict(json.loads(json.dumps(full.to_dict())))
    assert again.to_dict() == full.to_dict()
    assert again.mission == full.mission and again.guidance == full.guidance



# --------------------------------------------------------------------------- real simulation


def test_real_chunk_schema_and_oracle_accuracy(tmp_path):
    """4 real cases, paper dispersions, perfect density knowledge (oracle), with dataset."""
    from rhoguide.campaign import TARGET_ALTITUDES

    cfg = CampaignConfig(estimator="oracle", cases=4, chunk_size=2, seed=3, save_dataset=True)
    res = run_campaign(cfg, tmp_path / "o", backend="serial", progress=False)
    ds = res.dataset
    assert ds.sizes["case"] == 4 and ds.sizes["feature"] == 10
    assert ds["truth_density"].shape == (4, len(TARGET_ALTITUDES))
    assert (ds["status"].values == 0).all()
    # docs/design.md s.4: with perfect density the paper's dispersions stay feasible, p99 ~0.19 km;
    # 1 km leaves room for 4 draws while catching any real breakage (exponential: ~13 km).
    assert ds["miss_m"].max() < 1000.0
    length = ds["length"].values
    feats = ds["features"].values
    for i in range(4):
        assert np.isfinite(feats[i, : length[i]]).all()
        assert np.isnan(feats[i, length[i]:]).all()
    assert (ds["min_altitude_m"] <= ds["final_altitude_m"] + 1e-6).all()
    assert "features_measured" not in ds  # no noise: identical to features, not stored
    # the stored truth density is the case's truth table, re-realised from (seed, index)
    from rhoguide.campaign import truth_site, truth_table

    lat, lon = truth_site(cfg.mission)
    t = truth_table(draw(cfg.spec, 3, 2), cfg.spec, lat, lon)
    np.testing.assert_allclose(ds["truth_density"].values[2],
                               t.state(TARGET_ALTITUDES).density, rtol=1e-12)


def test_real_results_do_not_depend_on_chunk_size(tmp_path):
    """A case flies the same whatever else shares its lock-step batch (noise on, so the
    per-case noise streams are exercised too)."""
    kw = {"estimator": "fading-memory", "cases": 4, "seed": 5, "noise": True}
    a = run_campaign(CampaignConfig(chunk_size=1, **kw), tmp_path / "a", backend="serial",
                     progress=False).dataset
    b = run_campaign(CampaignConfig(chunk_size=4, **kw), tmp_path / "b", backend="serial",
                     progress=False).dataset
    xr.testing.assert_identical(a.drop_attrs(), b.drop_attrs())


def test_lstm_results_do_not_depend_on_chunk_size(tmp_path):
    """The lstm steps a chunk in blocks of 50 cases (tests/test_export.py checks those bit
    for bit); below 50, a chunk is one block, and BLAS rounds a float32 product of 2 rows
    differently from one of 6 in the last bits. Tolerance: that rounding (1e-7 of eta)
    carried through the closed loop moved the miss by at most 0.17 mm in 48 noisy cases;
    1 mm and a relative 1e-5 on every variable leave room and still catch any row that
    reads another row (a miss changes by metres)."""
    kw = {"estimator": "lstm", "cases": 6, "seed": 5, "noise": True}
    a = run_campaign(CampaignConfig(chunk_size=2, **kw), tmp_path / "a", backend="serial",
                     progress=False).dataset
    b = run_campaign(CampaignConfig(chunk_size=6, **kw), tmp_path / "b", backend="serial",
                     progress=False).dataset
    xr.testing.assert_allclose(a.drop_attrs(), b.drop_attrs(), rtol=1e-5, atol=1e-3)
    np.testing.assert_array_equal(a["reversals"].values, b["reversals"].values)


def test_auto_chunk_size():
    from rhoguide.campaign.config import auto_chunk_size, without_legacy_chunk

    # 50 (the earlier fixed default) up to 400 cases, then about 8 chunks, in multiples of
    # 50 (the lstm's row blocks) and at most 250 cases each
    assert [auto_chunk_size(n) for n in (1, 49, 50, 400, 401, 1000, 2000, 5000, 10**6)] == [
        50, 50, 50, 50, 100, 150, 250, 250, 250]
    cfg = CampaignConfig(estimator="oracle", cases=1000)
    assert cfg.chunk_size == 150 and cfg.chunk_auto and cfg.n_chunks == 7
    given = CampaignConfig(estimator="oracle", cases=1000, chunk_size=150)
    assert not given.chunk_auto and given == cfg  # the flag is not part of the config
    assert CampaignConfig.from_dict(cfg.to_dict()).to_dict() == cfg.to_dict()
    assert cfg.to_dict()["chunk_size"] == 150  # stored resolved, for --resume
    with pytest.raises(ConfigError, match="cases"):  # a bad case count names that field
        CampaignConfig(estimator="oracle", cases=0)
    # study configs stored with the earlier fixed 50 compare equal to the automatic one
    old = {"cases": 2000, "chunk_size": 50, "curriculum": {"chunk_size": 50, "seed": 1}}
    assert without_legacy_chunk(old) == {"cases": 2000, "curriculum": {"seed": 1}}
    assert without_legacy_chunk({"chunk_size": 20}) == {"chunk_size": 20}


def test_resume_takes_the_stored_chunk_size(tmp_path):
    """A campaign stored with another chunk size (the fixed 50 of earlier versions, or one
    given) resumes under the automatic default with its own chunks: no chunk runs twice."""
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_campaign(_config(tmp_path, cases=23, chunk_size=5), out, backend="serial",
                     progress=False, chunk_fn=_interrupt_at_chunk_two)
    assert finished_chunks(out) == {0, 1}
    auto = CampaignConfig(estimator="fake", cases=23, seed=11,
                          estimator_options={"marker_dir": str(tmp_path / "calls")})
    assert auto.chunk_size == 50
    res = run_campaign(auto, out, backend="serial", progress=False, resume=True,
                       chunk_fn=fake_chunk)
    assert _calls(tmp_path) == [0, 1, 2, 3, 4]  # chunks 0 and 1 were not flown again
    assert json.loads(res.config_path.read_text())["chunk_size"] == 5
    np.testing.assert_array_equal(res.dataset["case_index"].values, np.arange(23))


def test_cli_end_to_end(tmp_path):
    from typer.testing import CliRunner

    from rhoguide.cli import app

    runner = CliRunner()
    out = tmp_path / "c"
    args = ["campaign", "--estimator", "exponential", "--cases", "3", "--chunk-size", "2",
            "--backend", "serial", "--gamma0", "-15.7", "--out", str(out), "--json"]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)  # stdout holds exactly one JSON object
    assert summary["cases"] == 3 and summary["chunks_run"] == 2
    assert summary["gamma0_deg"] == pytest.approx(-15.7)
    stored = json.loads((out / "config.json").read_text())
    assert stored["gamma0"] == pytest.approx(np.deg2rad(-15.7))
    assert (out / "cases.nc").exists() and (out / "summary.json").exists()
    before = (out / "summary.json").read_bytes(), (out / "cases.nc").read_bytes()
    r2 = runner.invoke(app, [*args, "--resume"])
    assert r2.exit_code == 0, r2.output
    # a finished campaign resumed is left as it was: the summary still tells its real run
    assert json.loads(r2.stdout)["chunks_run"] == 2
    assert ((out / "summary.json").read_bytes(), (out / "cases.nc").read_bytes()) == before
    for bad, option in ((["--cases", "-2"], "--cases"), (["--estimator", "nope"], "--estimator"),
                        (["--backend", "dask", "--scheduler", "nowhere"], "--scheduler"),
                        (["--backend", "gpu"], "--backend")):
        argv = ["campaign", "--estimator", "oracle", "--cases", "2", "--out",
                str(tmp_path / "bad"), *bad]
        rb = runner.invoke(app, argv)
        assert rb.exit_code == 2, (bad, rb.output)
        assert option in rb.stderr and "Traceback" not in rb.output
        assert len(rb.stderr.strip().splitlines()) == 1


def test_real_campaign_identical_serially_in_processes_and_on_dask(tmp_path, monkeypatch):
    """The acceptance check of the campaign issue on the real simulator: a small noisy
    fading-memory campaign (noise seeds and filter state exercised) gives bit-identical
    per-case results serially, in two forked and two spawned local worker processes (8
    chunks: enough for the local backend to start both) and on a real dask LocalCluster."""
    from rhoguide.campaign.executors import START_METHOD_ENV

    cfg = CampaignConfig(estimator="fading-memory", cases=8, seed=5, chunk_size=1, noise=True)
    runs = {}
    for tag, kw in (("serial", {"backend": "serial"}),
                    ("fork", {"backend": "local", "workers": 2}),
                    ("spawn", {"backend": "local", "workers": 2}),
                    ("dask", {"backend": "dask", "workers": 2})):
        monkeypatch.setenv(START_METHOD_ENV, tag if tag in ("fork", "spawn") else "")
        runs[tag] = run_campaign(cfg, tmp_path / tag, progress=False, **kw).dataset
    assert (runs["serial"]["status"].values == 0).all()
    for tag in ("fork", "spawn", "dask"):
        for var in ("range_to_go_m", "crossrange_m", "miss_m", "peak_load_g", "status"):
            np.testing.assert_array_equal(runs["serial"][var].values, runs[tag][var].values,
                                          err_msg=f"{var} differs between serial and {tag}")


def test_cli_hints_at_the_trim_for_real_profiles_at_the_mission_angle(tmp_path, marsgram_dir):
    """A gram: campaign at the mission's fixed entry angle says on stderr that --gamma0 auto
    trims it on the source's mean; with --gamma0 given, or with --json, it says nothing."""
    from typer.testing import CliRunner

    from rhoguide.cli import app
    from rhoguide.cli._campaign import GRAM_ENTRY_HINT

    runner = CliRunner()
    src = f"gram:{marsgram_dir / 'LAT20N.txt.gz'}"
    base = ["campaign", "--estimator", "oracle", "--cases", "1", "--backend", "serial",
            "--dispersions", src, "--no-progress"]
    r = runner.invoke(app, [*base, "--out", str(tmp_path / "a")])
    assert r.exit_code == 0, r.output
    assert GRAM_ENTRY_HINT in r.stderr and "--gamma0 auto" in GRAM_ENTRY_HINT
    r = runner.invoke(app, [*base, "--gamma0", "auto", "--out", str(tmp_path / "b")])
    assert r.exit_code == 0, r.output
    assert GRAM_ENTRY_HINT not in r.stderr
    r = runner.invoke(app, [*base, "--json", "--out", str(tmp_path / "c")])
    assert r.exit_code == 0, r.output
    json.loads(r.stdout)
    assert GRAM_ENTRY_HINT not in r.stderr
