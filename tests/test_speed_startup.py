"""Campaign start-up (issue 14): the driver flies chunks while local workers start, kept
workers serve several campaigns, and training and curricula record their environment."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

sys.path.insert(0, str(Path(__file__).parent))

from rhoguide._environment import ENVIRONMENT_FILE  # noqa: E402
from rhoguide.campaign import (
    _local,  # noqa: E402
    run_campaign,  # noqa: E402
)
from rhoguide.campaign.executors import keep_workers  # noqa: E402
from test_campaign import _config, fake_chunk  # noqa: E402


def pid_chunk(task) -> xr.Dataset:
    """``fake_chunk`` that also records which process flew the chunk."""
    ds = fake_chunk(task)
    return ds.assign(pid=("case", np.full(task.n_cases, os.getpid(), dtype=np.int64)))


def _pids(res) -> set[int]:
    return set(res.dataset["pid"].values.tolist())


def test_a_one_chunk_campaign_is_flown_by_the_driver_alone(tmp_path):
    res = run_campaign(_config(tmp_path, cases=3, chunk_size=4), tmp_path / "one",
                       backend="local", workers=2, progress=False, chunk_fn=pid_chunk)
    assert _pids(res) == {os.getpid()}  # no worker process was started for it
    assert _local.kept_workers() == 0


def test_local_results_do_not_depend_on_who_flies_a_chunk(tmp_path):
    """Chunks flown by the driver's thread and by worker processes give what serial gives."""
    serial = run_campaign(_config(tmp_path, cases=17, chunk_size=2), tmp_path / "s",
                          backend="serial", progress=False, chunk_fn=pid_chunk).dataset
    local = run_campaign(_config(tmp_path, cases=17, chunk_size=2), tmp_path / "l",
                         backend="local", workers=2, progress=False, chunk_fn=pid_chunk).dataset
    xr.testing.assert_identical(serial.drop_vars("pid"), local.drop_vars("pid"))


def test_kept_workers_serve_every_campaign_inside(tmp_path, monkeypatch):
    # slow chunks: the first campaign's 20 chunks start both workers (4 chunks per worker)
    monkeypatch.setenv("RHOGUIDE_TEST_CHUNK_SLEEP", "0.3")
    with keep_workers():
        first = run_campaign(_config(tmp_path, cases=40, chunk_size=2), tmp_path / "a",
                             backend="local", workers=2, progress=False, chunk_fn=pid_chunk)
        assert _local.kept_workers() == 2
        pool = _local._Kept.pool
        # on a loaded machine the workers may still be importing when the campaign ends:
        # wait for them (a worker's start-up took up to 20 s at load 7)
        deadline = time.monotonic() + 180
        while pool.poll() < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        kept = set(pool.ready)
        assert len(kept) == 2 and os.getpid() not in kept
        second = run_campaign(_config(tmp_path, cases=8, chunk_size=2), tmp_path / "b",
                              backend="local", workers=2, progress=False, chunk_fn=pid_chunk)
        # the second campaign found both workers ready: they flew all of it, the driver none
        assert _pids(second) <= kept
        assert _pids(first) - {os.getpid()} <= kept
    assert _local.kept_workers() == 0  # stopped when the outermost block ended


def test_a_failed_chunk_with_kept_workers_drops_them(tmp_path):
    cfg = _config(tmp_path, cases=8, chunk_size=2)
    cfg = type(cfg).from_dict({**cfg.to_dict(), "estimator_options": {
        **cfg.estimator_options, "fail_chunks": [3]}})
    with keep_workers():
        with pytest.raises(Exception, match="injected failure in chunk 3"):
            run_campaign(cfg, tmp_path / "f", backend="local", workers=2, progress=False,
                         chunk_fn=fake_chunk)
        assert _local.kept_workers() == 0


def test_train_and_curriculum_write_environment_json(tmp_path, monkeypatch):
    from rhoguide.learning import curriculum as cur
    from rhoguide.learning.dataset import build_dataset, synthetic_cases
    from rhoguide.learning.train import train
    from test_learning import TINY

    ds = build_dataset(synthetic_cases(n_case=96, n_step=30, seed=0))
    from dataclasses import replace

    train(ds, replace(TINY, epochs=1, num_threads=1), tmp_path / "t", progress=False)
    env = json.loads((tmp_path / "t" / ENVIRONMENT_FILE).read_text())
    assert env["torch"] and env["numpy"] and "command" in env

    def stop(*a, **k):  # the curriculum's first campaign: we only need what precedes it
        raise RuntimeError("stop here")

    monkeypatch.setattr(cur, "run_campaign", stop)
    with pytest.raises(RuntimeError, match="stop here"):
        cur.run_curriculum(cur.CurriculumConfig(cases=10), tmp_path / "c", backend="serial",
                           progress=False, log=lambda s: None)
    env = json.loads((tmp_path / "c" / ENVIRONMENT_FILE).read_text())
    assert env["rhoguide"] and (env["git"] is None or "commit" in env["git"])


def test_a_campaign_and_its_summary_do_not_import_matplotlib(tmp_path):
    """matplotlib costs about a second to import: a campaign, its summary and the evaluation
    package's tables load it only when a figure is asked for (a fresh interpreter, so that
    no other test's import counts)."""
    import subprocess

    code = (
        "import sys, rhoguide\n"
        f"r = rhoguide.campaign(estimator='exponential', cases=2, out=r'{tmp_path / 'c'}')\n"
        "r.summary(); r.table()\n"
        "import rhoguide.evaluation as ev\n"
        "assert 'matplotlib' not in sys.modules, 'matplotlib was imported'\n"
        "ev.plot_flight  # the figures load on first use\n"
        "assert 'matplotlib' in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)
