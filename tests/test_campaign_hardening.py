"""Campaign hardening (issue 15): implausible campaigns, the directory lock, shards that must
belong to the config, corrupt shards, SIGTERM and orphaned workers.

The chunk function here is a fake (module level, so spawned workers and ``python -c``
children can import it): every case gets the status and miss of the environment variables
``RHOGUIDE_FAKE_STATUS`` / ``RHOGUIDE_FAKE_MISS_M`` and sleeps ``RHOGUIDE_FAKE_SLEEP`` s.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from rhoguide.campaign import CampaignConfig, draw_many, params_dataset, run_campaign, storage
from rhoguide.errors import ConfigError

TESTS = Path(__file__).resolve().parent
STATUS_ATTRS = {"flag_values": np.array([0, 1, 2], dtype=np.int8),
                "flag_meanings": "landed skip_out crashed"}


def fake_chunk(task) -> xr.Dataset:
    _record_pid()
    time.sleep(float(os.environ.get("RHOGUIDE_FAKE_SLEEP", "0")))
    params = task.params()
    n = len(params)
    ds = params_dataset(params)
    status = int(os.environ.get("RHOGUIDE_FAKE_STATUS", "0"))
    base = float(os.environ.get("RHOGUIDE_FAKE_MISS_M", "300"))
    miss = base + np.array([p.dust for p in params])
    ds["status"] = ("case", np.full(n, status, dtype=np.int8))
    ds["status"].attrs.update(STATUS_ATTRS)
    for name in ("range_to_go_m", "miss_m"):
        ds[name] = ("case", miss)
    for name, v in (("crossrange_m", 0.0), ("final_altitude_m", 11e3),
                    ("final_speed_mps", 450.0), ("peak_load_g", 8.0),
                    ("time_of_flight_s", 140.0)):
        ds[name] = ("case", np.full(n, v))
    ds["guidance_calls"] = ("case", np.full(n, 70, dtype=np.int32))
    ds["reversals"] = ("case", np.full(n, 2, dtype=np.int32))
    ds.attrs.update(config=task.config.to_json(), estimator=task.config.estimator)
    return ds


def _cfg(cases: int = 6, chunk_size: int = 2, seed: int = 1, **kw) -> CampaignConfig:
    return CampaignConfig(estimator="fake", cases=cases, chunk_size=chunk_size, seed=seed, **kw)


def _run(out: Path, cfg: CampaignConfig | None = None, **kw):
    return run_campaign(cfg or _cfg(), out, backend="serial", progress=False,
                        chunk_fn=fake_chunk, **kw)


# ------------------------------------------------------------------ item 21: implausible runs


def _cli(monkeypatch, tmp_path: Path, status: int, miss_m: float):
    """``rhoguide campaign`` (real CLI) with the chunk function replaced by the fake."""
    from typer.testing import CliRunner

    import rhoguide.campaign as campaign_pkg
    from rhoguide.cli import app

    real = campaign_pkg.run_campaign

    def patched(config, out_dir, **kw):
        return real(config, out_dir, **{**kw, "chunk_fn": fake_chunk})

    monkeypatch.setattr(campaign_pkg, "run_campaign", patched)
    monkeypatch.setenv("RHOGUIDE_FAKE_STATUS", str(status))
    monkeypatch.setenv("RHOGUIDE_FAKE_MISS_M", str(miss_m))
    out = tmp_path / f"c{status}-{int(miss_m)}"
    args = ["campaign", "--estimator", "exponential", "--cases", "4", "--chunk-size", "2",
            "--backend", "serial", "--no-progress", "--out", str(out), "--json"]
    return CliRunner().invoke(app, args), out


def test_nothing_landed_warns_and_exits_3(monkeypatch, tmp_path):
    r, out = _cli(monkeypatch, tmp_path, status=2, miss_m=400.0)  # all crashed near the target
    assert r.exit_code == 3, r.output
    assert "warning: no case landed: 0 of 4 (crashed 4)" in r.stderr
    summary = json.loads(r.stdout)
    assert summary["within_2km"] == 0.0 and summary["landed"] == 0 and summary["cases"] == 4
    assert summary["mean_landed_km"] is None
    assert (out / "cases.nc").exists()  # the results are still written


def test_absurd_mean_miss_warns_and_exits_3(monkeypatch, tmp_path):
    r, _ = _cli(monkeypatch, tmp_path, status=0, miss_m=513e3)  # "lands" 513 km away
    assert r.exit_code == 3, r.output
    assert "mean miss over all 4 cases is 513.0 km (> 50 km" in r.stderr
    r, _ = _cli(monkeypatch, tmp_path, status=0, miss_m=400.0)
    assert r.exit_code == 0, r.output
    assert "warning" not in r.stderr
    assert json.loads(r.stdout)["warnings"] == []


def test_campaign_help_documents_exit_codes():
    from typer.testing import CliRunner

    from rhoguide.cli import app

    r = CliRunner().invoke(app, ["campaign", "--help"], terminal_width=200)
    assert r.exit_code == 0
    text = " ".join(r.stdout.split())
    assert "3 the campaign finished but is implausible" in text
    assert "50 km" in text


# ------------------------------------------------------------------ item 14: directory lock

_CHILD = """
import os, sys, time
sys.path.insert(0, {tests!r})
from pathlib import Path
from test_campaign_hardening import _cfg, fake_chunk
from rhoguide.campaign import run_campaign, CampaignInterrupted
from rhoguide.errors import ConfigError
go = Path({go!r})
while not go.exists():  # start both writers at the same moment
    time.sleep(0.005)
try:
    run_campaign(_cfg(cases={cases}, chunk_size=2, seed={seed}), Path({out!r}),
                 backend={backend!r}, workers=2, progress=False, chunk_fn=fake_chunk)
except ConfigError as exc:
    print("refused:", exc, flush=True)
    sys.exit(2)
except CampaignInterrupted as exc:
    print(exc, flush=True)
    sys.exit(130)
print("done", flush=True)
"""


def _child(tmp_path: Path, seed: int, out: Path, go: Path, cases: int = 6,
           backend: str = "serial", sleep: str = "1", pids: Path | None = None,
           start_method: str | None = None):
    script = _CHILD.format(tests=str(TESTS), go=str(go), cases=cases, seed=seed, out=str(out),
                           backend=backend)
    env = {**os.environ, "RHOGUIDE_FAKE_SLEEP": sleep}
    if start_method is not None:
        env["RHOGUIDE_START_METHOD"] = start_method
    if pids is not None:
        env["RHOGUIDE_FAKE_PIDS"] = str(pids)
    return subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def test_two_campaigns_into_one_directory_one_is_refused(tmp_path):
    out, go = tmp_path / "out", tmp_path / "go"
    procs = {seed: _child(tmp_path, seed, out, go) for seed in (5, 6)}
    time.sleep(2.0)  # both children imported and waiting
    go.touch()
    res = {seed: p.communicate(timeout=120) for seed, p in procs.items()}
    codes = {seed: p.returncode for seed, p in procs.items()}
    assert sorted(codes.values()) == [0, 2], res
    winner = next(s for s, c in codes.items() if c == 0)
    loser = next(s for s, c in codes.items() if c == 2)
    assert "is in use by another running campaign" in res[loser][0], res[loser]
    assert f"pid {procs[winner].pid}" in res[loser][0]
    stored = json.loads((out / "config.json").read_text())
    assert stored["seed"] == winner
    with xr.open_dataset(out / "cases.nc", engine="h5netcdf") as ds:
        want = [p.dust for p in draw_many(_cfg().spec, winner, range(6))]
        np.testing.assert_array_equal(ds["dust"].values, want)  # every case is the winner's
    # the lock dies with its holder: the directory can be resumed afterwards
    _run(out, _cfg(cases=6, seed=winner), resume=True)


def test_cli_refuses_a_directory_held_by_a_running_campaign(tmp_path):
    out = tmp_path / "held"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom rhoguide.campaign import storage\n"
         f"with storage.locked({str(out)!r}):\n    print('locked', flush=True)\n"
         "    time.sleep(120)\n"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        rhoguide = Path(sys.executable).with_name("rhoguide")
        r = subprocess.run([str(rhoguide), "campaign", "--estimator", "exponential",
                            "--cases", "2", "--out", str(out), "--no-progress"],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, r.stderr
        assert "is in use by another running campaign" in r.stderr
        assert f"pid {holder.pid}" in r.stderr
        assert "Traceback" not in r.stderr
        assert not (out / "config.json").exists()  # the refused run wrote nothing
    finally:
        holder.kill()
        holder.wait()


# ------------------------------------------------------- item 15: shards belong to the config


def test_resume_refuses_a_foreign_shard(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _run(a, _cfg(seed=1))
    _run(b, _cfg(seed=2))
    os.replace(storage.shard_path(a, 1), storage.shard_path(b, 1))  # seed-1 cases into b
    with pytest.raises(ConfigError, match=r"chunk-00001\.npz was not written under this"):
        _run(b, _cfg(seed=2), resume=True)


def test_resume_refuses_shards_after_config_json_was_edited(tmp_path):
    out = tmp_path / "o"
    _run(out, _cfg(seed=1))
    storage.shard_path(out, 2).unlink()  # one chunk left to do
    cfg = json.loads((out / "config.json").read_text())
    cfg["seed"] = 7  # hand-edited: would relabel the seed-1 shards as seed 7
    (out / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ConfigError, match="config.json was edited"):
        _run(out, _cfg(seed=7), resume=True)


def test_every_shard_records_the_config_hash_and_legacy_shards_still_resume(tmp_path):
    out = tmp_path / "o"
    _run(out, _cfg(seed=1))
    digest = storage.config_hash(json.loads((out / "config.json").read_text()))
    for c in range(3):
        assert storage.read_shard(storage.shard_path(out, c)).attrs[
            storage.SHARD_HASH_ATTR] == digest
    # a shard written before shards had hashes (only its `config` attribute, and netCDF as
    # shards then were) is accepted
    p = storage.shard_path(out, 0)
    legacy = storage.read_shard(p)
    del legacy.attrs[storage.SHARD_HASH_ATTR]
    p.unlink()
    legacy.to_netcdf(p.with_suffix(".nc"), engine="h5netcdf")
    storage.shard_path(out, 2).unlink()
    res = _run(out, _cfg(seed=1), resume=True)
    assert res.chunks_run == 1 and res.chunks_skipped == 2


def test_gram_source_is_hashed_and_a_swapped_file_is_refused(tmp_path, marsgram_dir):
    import shutil

    src = tmp_path / "LAT.txt.gz"
    shutil.copy(marsgram_dir / "LAT60N.txt.gz", src)
    out = tmp_path / "o"
    cfg = _cfg(cases=4, dispersions=f"gram:{src}")
    _run(out, cfg)
    stored = json.loads((out / "config.json").read_text())
    import hashlib

    assert stored["truth_sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    storage.shard_path(out, 1).unlink()
    shutil.copy(marsgram_dir / "LAT60S.txt.gz", src)  # same path, other atmospheres
    with pytest.raises(ConfigError, match=r"truth_sha256.*not the file the campaign started"):
        _run(out, cfg, resume=True)
    shutil.copy(marsgram_dir / "LAT60N.txt.gz", src)  # the original content resumes
    assert _run(out, cfg, resume=True).chunks_run == 1


# ------------------------------------------------------------- item 16: corrupt shards


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_corrupt_shard_is_set_aside_and_recomputed(tmp_path, capsys, damage):
    ref = _run(tmp_path / "ref").dataset
    out = tmp_path / "o"
    _run(out)
    p = storage.shard_path(out, 1)
    data = p.read_bytes()
    p.write_bytes({"truncate": data[: len(data) // 2], "garbage": b"\x00junk" * 100,
                   "empty": b""}[damage])
    res = _run(out, resume=True)
    err = capsys.readouterr().err
    assert f"shard {p} is unreadable" in err and "set aside as chunk-00001.npz.corrupt" in err
    assert (p.parent / "chunk-00001.npz.corrupt").exists()
    assert res.chunks_run == 1 and res.chunks_skipped == 2
    xr.testing.assert_identical(res.dataset.drop_attrs(), ref.drop_attrs())


# ----------------------------------------------------- item 19: SIGTERM, orphaned workers


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state not in ("Z", "X")


def _processes_with_env(marker: str) -> list[int]:
    """Live processes whose environment holds ``marker`` (a driver's family: it, its pool
    workers and the multiprocessing resource tracker inherit it)."""
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                env = (p / "environ").read_bytes().split(b"\0")
            except OSError:
                continue
            if marker.encode() in env and _alive(int(p.name)):
                out.append(int(p.name))
    return out


def _wait_for_pids(d: Path, n: int, timeout: float = 60.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pids = sorted({int(p.name) for p in d.iterdir()}) if d.exists() else []
        if len(pids) >= n:
            return pids
        time.sleep(0.05)
    raise AssertionError(f"only {pids} workers started")


def _record_pid() -> None:
    d = os.environ.get("RHOGUIDE_FAKE_PIDS")
    if d:
        Path(d).mkdir(parents=True, exist_ok=True)
        (Path(d) / str(os.getpid())).touch()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_sigkilled_driver_leaves_no_orphan_workers(tmp_path, method):
    go, pids_dir = tmp_path / "go", tmp_path / "pids"
    go.touch()
    proc = _child(tmp_path, 1, tmp_path / "out", go, cases=40, backend="local", sleep="30",
                  pids=pids_dir, start_method=method)
    workers = _wait_for_pids(pids_dir, 2)
    assert all(_alive(w) for w in workers)
    # the driver and its two workers (spawn also starts multiprocessing's resource tracker)
    family = _processes_with_env(f"RHOGUIDE_FAKE_PIDS={pids_dir}")
    assert set(workers) <= set(family) and proc.pid in family
    assert len(family) >= (4 if method == "spawn" else 3)
    proc.kill()  # SIGKILL: the driver cannot clean up
    proc.communicate(timeout=30)
    t0 = time.monotonic()
    while any(_alive(w) for w in family) and time.monotonic() < t0 + 10:
        time.sleep(0.1)
    left = [w for w in family if _alive(w)]
    assert not left, f"pool workers / resource tracker {left} outlived their driver"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_sigterm_is_handled_like_sigint(tmp_path, method):
    """SIGTERM to the driver: its workers stop too, under either start method (a forked
    worker has the driver's handlers reset to the defaults)."""
    go, pids_dir, out = tmp_path / "go", tmp_path / "pids", tmp_path / "out"
    go.touch()
    proc = _child(tmp_path, 1, out, go, cases=40, backend="local", sleep="0.3", pids=pids_dir,
                  start_method=method)
    workers = _wait_for_pids(pids_dir, 2)
    deadline = time.monotonic() + 60
    while len(storage.finished_chunks(out)) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, (stdout, stderr)
    assert "interrupted" in stdout and "--resume" in stdout
    done = storage.finished_chunks(out)
    assert 2 <= len(done) < 20
    deadline = time.monotonic() + 10
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers)
    res = _run(out, _cfg(cases=40, chunk_size=2, seed=1), resume=True)
    np.testing.assert_array_equal(res.dataset["case_index"].values, np.arange(40))
