"""Kill-and-resume soak (issue 15): a campaign and a training run are killed at random moments
(SIGKILL and SIGINT alternately) and resumed each time; the final results must be bit-identical
to an uninterrupted run, with nothing lost and nothing duplicated.

    .venv/bin/python scripts/kill_resume_soak.py [--kills 10] [--cases 120] [--epochs 12]
                                                 [--seed 0] [--keep DIR]

Each part first runs uninterrupted (its wall time T sets the kill window, 0.15 T .. 0.9 T
after each start), then restarts with ``--resume`` after every kill until the run finishes.
Prints one line per kill and a JSON summary; exit 0 only when both parts end bit-identical.
About 10-20 minutes on a busy 2-core machine with the defaults.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CLI = [sys.executable, "-c", "from rhoguide.cli import app; app(prog_name='rhoguide')"]


def _start(argv: list[str], log: Path) -> subprocess.Popen:
    with open(log, "ab") as f:
        return subprocess.Popen(CLI + argv, stdout=f, stderr=subprocess.STDOUT,
                                start_new_session=True)


def _timed(argv: list[str], log: Path) -> float:
    t0 = time.perf_counter()
    p = _start(argv, log)
    if p.wait() != 0:
        raise SystemExit(f"uninterrupted run failed (exit {p.returncode}); see {log}")
    return time.perf_counter() - t0


def _soak(name: str, argv_for, done, check, kills: int, window: float, rng: random.Random,
          log: Path) -> dict:
    """Start, kill at a random moment, resume, ... until ``kills`` kills were delivered.
    ``argv_for(round, first)`` gives the command of a round's run, ``done(round)`` says if the
    round's run finished, ``check(round)`` compares its results with the uninterrupted run.
    A run that finishes before its kill ends the round; the next round starts afresh in a new
    folder, so every kill falls in a run that still had work to do."""
    try:
        return _rounds(name, argv_for, done, check, kills, window, rng, log)
    finally:
        for q in _LIVE:  # a run left behind by an error here: end its process group
            if q.poll() is None:
                os.killpg(q.pid, signal.SIGKILL)


_LIVE: list[subprocess.Popen] = []


def _rounds(name, argv_for, done, check, kills, window, rng, log) -> dict:
    delivered, starts, exits, rounds = 0, 0, [], []
    rnd, first = 1, True
    while True:
        p = _start(argv_for(rnd, first), log)
        _LIVE.append(p)
        first = False
        starts += 1
        if delivered < kills:
            delay = rng.uniform(0.1, 0.7) * window
            sig = signal.SIGKILL if delivered % 2 == 0 else signal.SIGINT
            try:
                p.wait(timeout=delay)
                exits.append(p.returncode)
                print(f"{name}: round {rnd} run {starts} finished before its kill "
                      f"({delay:.1f} s)", flush=True)
            except subprocess.TimeoutExpired:
                p.send_signal(sig)
                try:
                    rc = p.wait(timeout=120)
                except subprocess.TimeoutExpired:
                    p.kill()
                    rc = p.wait()
                if sig == signal.SIGKILL:  # the driver cannot clean up: reap its group
                    try:
                        os.killpg(p.pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
                delivered += 1
                exits.append(rc)
                print(f"{name}: kill {delivered}/{kills} {sig.name} after {delay:.1f} s "
                      f"-> exit {rc}", flush=True)
                continue
        else:
            exits.append(p.wait())
        if done(rnd):
            rounds.append(check(rnd))
            print(f"{name}: round {rnd} finished: {json.dumps(rounds[-1])}", flush=True)
            if delivered >= kills:
                return {"kills": delivered, "starts": starts, "exit_codes": exits,
                        "rounds": rounds, "ok": all(r["ok"] for r in rounds)}
            rnd, first = rnd + 1, True
        if starts > 4 * kills + 10:
            raise SystemExit(f"{name}: not finished after {starts} starts; see {log}")


def campaign_part(tmp: Path, args, rng: random.Random) -> dict:
    import numpy as np
    import xarray as xr

    base = ["campaign", "--estimator", "fading-memory", "--cases", str(args.cases),
            "--chunk-size", str(max(1, args.cases // 24)), "--workers", "2", "--noise",
            "--seed", str(args.seed), "--no-progress"]
    ref, soak = tmp / "campaign-ref", tmp / "campaign-soak"
    t = _timed([*base, "--out", str(ref)], tmp / "campaign-ref.log")
    print(f"campaign: uninterrupted {args.cases} cases in {t:.1f} s", flush=True)

    def argv(rnd: int, first: bool) -> list[str]:
        d = soak / str(rnd)
        resume = not first and (d / "config.json").exists()
        return [*base, "--out", str(d), *(["--resume"] if resume else [])]

    def check(rnd: int) -> dict:
        with xr.open_dataset(ref / "cases.nc", engine="h5netcdf") as a, \
                xr.open_dataset(soak / str(rnd) / "cases.nc", engine="h5netcdf") as b:
            a, b = a.load(), b.load()
        idx = np.asarray(b["case_index"].values)
        same = [v for v in a.data_vars if v in b and a[v].equals(b[v])]
        differ = sorted(set(a.data_vars) ^ set(same) | (set(b.data_vars) - set(a.data_vars)))
        return {"cases": int(b.sizes["case"]), "unique_cases": int(np.unique(idx).size),
                "variables": len(a.data_vars), "identical_variables": len(same),
                "differ": differ,
                "ok": bool(b.sizes["case"] == args.cases and np.unique(idx).size == args.cases
                           and not differ)}

    res = _soak("campaign", argv, lambda rnd: (soak / str(rnd) / "cases.nc").exists(), check,
                args.kills, t, rng, tmp / "campaign-soak.log")
    res["uninterrupted_s"] = round(t, 1)
    return res


def training_part(tmp: Path, args, rng: random.Random) -> dict:
    import torch

    code = ("from rhoguide.learning.dataset import build_dataset, synthetic_cases, save_dataset;"
            f"save_dataset(build_dataset(synthetic_cases(n_case=240, n_step=60, seed=1)), "
            f"{str(tmp / 'ds.nc')!r})")
    subprocess.run([sys.executable, "-c", code], check=True)
    base = ["train", "--dataset", str(tmp / "ds.nc"), "--preset", "quick", "--epochs",
            str(args.epochs), "--n-train", "160", "--n-val", "40", "--device", "cpu",
            "--seed", str(args.seed), "--no-progress"]
    ref, soak = tmp / "train-ref", tmp / "train-soak"
    t = _timed([*base, "--out", str(ref)], tmp / "train-ref.log")
    print(f"training: uninterrupted {args.epochs} epochs in {t:.1f} s", flush=True)

    def finished(rnd: int) -> bool:
        h = soak / str(rnd) / "history.json"
        return h.exists() and len(json.loads(h.read_text())["epoch"]) == args.epochs \
            and (soak / str(rnd) / "loss.png").exists()

    def argv(rnd: int, first: bool) -> list[str]:
        return [*base, "--out", str(soak / str(rnd)), *([] if first else ["--resume"])]

    def check(rnd: int) -> dict:
        d = soak / str(rnd)
        ha = json.loads((ref / "history.json").read_text())
        hb = json.loads((d / "history.json").read_text())
        same_losses = ha["train_loss"] == hb["train_loss"] and ha["val_loss"] == hb["val_loss"]
        weights = {}
        for name in ("last.pt", "best.pt"):
            a = torch.load(ref / name, weights_only=True)["state_dict"]
            b = torch.load(d / name, weights_only=True)["state_dict"]
            weights[name] = a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
        left = sorted(p.name for p in d.glob("*.tmp")) + sorted(p.name for p in d.glob(".*.tmp"))
        listed = hb["epoch"] == list(range(1, args.epochs + 1))
        return {"epochs": len(hb["epoch"]), "epochs_in_order_once": listed,
                "identical_losses": same_losses, "identical_weights": weights,
                "temp_files_left": left,
                "ok": bool(same_losses and all(weights.values()) and not left and listed)}

    res = _soak("training", argv, finished, check, args.kills, t, rng, tmp / "train-soak.log")
    res["uninterrupted_s"] = round(t, 1)
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=10)
    ap.add_argument("--cases", type=int, default=120)
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0, help="kill schedule and run seed")
    ap.add_argument("--keep", type=Path, default=None, help="keep the runs in this folder")
    ap.add_argument("--only", choices=("campaign", "training"), default=None)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    tmp = args.keep or Path(tempfile.mkdtemp(prefix="rhoguide-soak-"))
    tmp.mkdir(parents=True, exist_ok=True)
    out = {}
    try:
        if args.only in (None, "campaign"):
            out["campaign"] = campaign_part(tmp, args, rng)
        if args.only in (None, "training"):
            out["training"] = training_part(tmp, args, rng)
    finally:
        if args.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(out, indent=1))
    return 0 if all(v["ok"] for v in out.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
