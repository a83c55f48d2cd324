"""Feed the CLI malformed inputs and tabulate what each does (issue 15 item 20).

Every input is tried as a new user would: a ``rhoguide`` subprocess in a scratch folder. For
each one the table gives the exit code, the last line the command printed on stderr, and a
verdict: ``ok`` (non-zero exit, one-line message, no traceback, earlier
results untouched), ``warned`` (an input that may run, with a warning naming the problem),
``TRACEBACK``, ``ACCEPTED`` (exit 0 for an input that must be refused), ``LOST`` (a file that
existed before the command was changed by it), ``LEFT BEHIND`` (a failed command left a file,
such as a config.json that would refuse the rerun) or ``FAILED`` (a legitimate input, such as
resuming a finished campaign, that did not exit 0).

    .venv/bin/python scripts/bad_inputs.py [--out docs/hardening-table.md] [-k SUBSTRING]

Needs real MarsGRAM output (folder ``$RHOGUIDE_SHARED/data/marsgram``) for the GRAM rows (skipped
without them). About 15 minutes on a busy 2-core machine, mostly interpreter and torch start-up.
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("RHOGUIDE_SHARED", REPO.parent / "shared")) / "data" / "marsgram"
EXE = [sys.executable, "-c", "from rhoguide.cli import app; app(prog_name='rhoguide')"]


@dataclass
class Case:
    """One malformed input: ``argv`` after ``rhoguide``; ``setup(tmp)`` builds its files;
    ``keep`` names files (relative to tmp) that must be unchanged afterwards."""

    kind: str
    what: str
    argv: Callable[[Path], list[str]]
    setup: Callable[[Path], None] = lambda tmp: None
    keep: tuple[str, ...] = ()
    needs_gram: bool = False
    needs_user: bool = False
    absent: tuple[str, ...] = ()  # files (relative to tmp) the failed command must not leave
    warns: str = ""  # an input that may run, with this warning on stderr
    succeeds: bool = False  # a legitimate input that must exit 0 and leave ``keep`` as it was
    result: dict = field(default_factory=dict)


# -- fixtures ---------------------------------------------------------------------------------
def _run(argv: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(EXE + argv, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "COLUMNS": "200"})


def build_fixtures(tmp: Path) -> None:
    """A finished 2-case campaign with its data set, a tiny trained model, GRAM copies."""
    camp = tmp / "camp"
    r = _run(["campaign", "--estimator", "exponential", "--cases", "2", "--chunk-size", "1",
              "--backend", "serial", "--save-dataset", "--out", str(camp), "--no-progress"],
             tmp)
    if r.returncode != 0:
        raise SystemExit(f"fixture campaign failed:\n{r.stderr}")
    code = (
        "import sys, torch; torch.set_num_threads(1)\n"
        "from rhoguide.learning.dataset import build_dataset, synthetic_cases, save_dataset\n"
        "from rhoguide.learning.train import TrainConfig, train\n"
        "ds = build_dataset(synthetic_cases(n_case=40, n_step=30, seed=0))\n"
        f"save_dataset(ds, {str(tmp / 'ds.nc')!r})\n"
        "train(ds, TrainConfig(epochs=1, batch_size=8, hidden=8, layers=1, n_train=24, "
        f"n_val=8, device='cpu'), {str(tmp / 'run')!r}, progress=False)\n"
        "torch.save(torch.nn.Linear(3, 2).state_dict(), "
        f"{str(tmp / 'linear.pt')!r})\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=tmp)
    if (SHARED / "LAT60N.txt.gz").exists():
        shutil.copy(SHARED / "LAT60N.txt.gz", tmp / "LAT60N.txt.gz")


def _write(rel: str, data: bytes | str) -> Callable[[Path], None]:
    def setup(tmp: Path) -> None:
        p = tmp / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return setup


def _gram_lines(tmp: Path) -> list[str]:
    with gzip.open(tmp / "LAT60N.txt.gz", "rt") as f:
        return f.read().splitlines()


def _gram_variant(rel: str, edit: Callable[[list[str]], list[str]]) -> Callable[[Path], None]:
    def setup(tmp: Path) -> None:
        lines = edit(_gram_lines(tmp))
        (tmp / rel).write_text("\n".join(lines) + "\n")
    return setup


def _swap_rows(lines: list[str]) -> list[str]:
    lines = list(lines)
    lines[20], lines[21] = lines[21], lines[20]
    return lines


def _set_density(value: str) -> Callable[[list[str]], list[str]]:
    def edit(lines: list[str]) -> list[str]:
        lines = list(lines)
        cols = lines[30].split()
        cols[4] = value  # DENSTOT
        lines[30] = "  ".join(cols)
        return lines
    return edit


def _truncated_gzip(tmp: Path) -> None:
    data = (tmp / "LAT60N.txt.gz").read_bytes()
    (tmp / "LATcut.txt.gz").write_bytes(data[: len(data) // 2])


def _copy_camp(name: str, then: Callable[[Path], None] = lambda d: None):
    def setup(tmp: Path) -> None:
        shutil.copytree(tmp / "camp", tmp / name)
        then(tmp / name)
    return setup


def _plain_campaign(tmp: Path) -> None:
    _run(["campaign", "--estimator", "exponential", "--cases", "1", "--backend", "serial",
          "--out", str(tmp / "c_plain"), "--no-progress"], tmp)


def _corrupt_shard(d: Path) -> None:
    shard = sorted((d / "shards").iterdir())[0]
    shard.write_bytes(shard.read_bytes()[:100])


def _bad_config(d: Path) -> None:
    (d / "config.json").write_text('{"estimator": "exponential", "cases": ')


def _readonly(tmp: Path) -> None:
    (tmp / "ro").mkdir()
    os.chmod(tmp / "ro", 0o555)


def _truncated_pt(tmp: Path) -> None:
    data = (tmp / "run" / "best.pt").read_bytes()
    (tmp / "cut.pt").write_bytes(data[: len(data) // 3])


def _only_best(tmp: Path) -> None:
    shutil.copytree(tmp / "run", tmp / "run_b")
    (tmp / "run_b" / "last.pt").unlink()


_FRESH = iter(range(10**6))


def _campaign(*extra: str, out: str | None = None) -> Callable[[Path], list[str]]:
    """A 2-case serial campaign into ``out`` (default: a fresh folder of its own)."""
    name = out or f"c_new{next(_FRESH)}"

    def argv(tmp: Path) -> list[str]:
        args = ["campaign", "--estimator", "exponential", "--cases", "2", "--chunk-size", "2",
                "--backend", "serial", "--no-progress", "--out", str(tmp / name)]
        return args + [a.replace("TMP", str(tmp)) for a in extra]
    return argv


def _cmd(*args: str) -> Callable[[Path], list[str]]:
    return lambda tmp: [a.replace("TMP", str(tmp)) for a in args]


def _fly(*extra: str) -> Callable[[Path], list[str]]:
    return _cmd("fly", *extra)


#: The fixture campaign's options, for the inputs that resume a copy of it.
SAME = ("--chunk-size", "1", "--save-dataset")


def cases() -> list[Case]:
    C = Case
    gram = "gram:TMP/"
    return [
        # GRAM truth sources
        C("gram", "empty GRAM file", _campaign("--dispersions", gram + "empty.txt", out="c_e"),
          _write("empty.txt", ""), absent=("c_e/config.json",)),
        C("gram", "GRAM file with the wrong columns", _campaign("--dispersions", gram + "cols.txt"),
          _write("cols.txt", "# a b c\n1 2 3\n4 5 6\n")),
        C("gram", "binary GRAM file", _campaign("--dispersions", gram + "bin.txt"),
          _write("bin.txt", bytes(range(256)) * 8)),
        C("gram", "folder with no GRAM files", _campaign("--dispersions", gram + "emptydir"),
          lambda tmp: (tmp / "emptydir").mkdir()),
        C("gram", "a .dat file", _campaign("--dispersions", gram + "prof.dat"),
          _write("prof.dat", "1 2 3\n")),
        C("gram", "missing GRAM path", _campaign("--dispersions", gram + "nope.txt")),
        C("gram", "truncated gzip", _campaign("--dispersions", gram + "LATcut.txt.gz"),
          _truncated_gzip, needs_gram=True),
        C("gram", "altitudes not increasing (two rows swapped)",
          _campaign("--dispersions", gram + "swap.txt"), _gram_variant("swap.txt", _swap_rows),
          needs_gram=True, warns="MarsGramWarning"),
        C("gram", "NaN density", _campaign("--dispersions", gram + "nan.txt"),
          _gram_variant("nan.txt", _set_density("nan")), needs_gram=True),
        C("gram", "negative density", _campaign("--dispersions", gram + "neg.txt"),
          _gram_variant("neg.txt", _set_density("-1.0E-02")), needs_gram=True),
        C("gram", "fly --atmosphere gram: with a binary file",
          _fly("--atmosphere", gram + "bin.txt"), _write("bin.txt", bytes(range(256)) * 8)),
        C("gram", "fly --atmosphere gram: profile index beyond the file",
          _fly("--atmosphere", "gram:TMP/LAT60N.txt.gz", "--seed", "100000"),
          needs_gram=True),
        # dispersions and flight options
        C("options", "uniform:rpscale=1..2 (a range where a number is expected)",
          _campaign("--dispersions", "uniform:rpscale=1..2")),
        C("options", "duplicated key in --dispersions",
          _campaign("--dispersions", "uniform:dust=0.1..0.5,dust=0.2..0.3")),
        C("options", "unknown --dispersions preset", _campaign("--dispersions", "wild")),
        C("options", "unknown key in --dispersions", _campaign("--dispersions", "uniform:foo=1")),
        C("options", "--cases 0", _campaign("--cases", "0")),
        C("options", "--cases 1e9 (not an integer)", _campaign("--cases", "1e9")),
        C("options", "--cases 1000000000", _campaign("--cases", "1000000000")),
        C("options", "--chunk-size 0", _campaign("--chunk-size", "0")),
        C("options", "--seed -1", _campaign("--seed", "-1")),
        C("options", "--workers 0", _campaign("--workers", "0", "--backend", "local")),
        C("options", "--gamma0 abc", _campaign("--gamma0", "abc")),
        C("options", "--gamma0 10 (positive: exit upward)", _campaign("--gamma0", "10")),
        C("options", "--gamma0 nan", _campaign("--gamma0", "nan")),
        C("options", "unknown --estimator", _campaign("--estimator", "magic")),
        C("options", "--model with a non-LSTM estimator", _campaign("--model", "TMP/run/best.pt")),
        C("options", "--scheduler without --backend dask",
          _campaign("--scheduler", "tcp://127.0.0.1:1")),
        C("options", "unreachable Dask scheduler",
          _campaign("--backend", "dask", "--scheduler", "tcp://127.0.0.1:9", out="c_dask"),
          absent=("c_dask/config.json",)),
        C("options", "bad --deploy-box", _campaign("--deploy-box", "mach=2..1")),
        C("options", "unknown --deploy-box key", _campaign("--deploy-box", "color=1..2")),
        C("options", "fly --case -1", _fly("--seed", "0", "--case", "-1")),
        C("options", "fly --atmosphere unknown", _fly("--atmosphere", "venus")),
        C("options", "fly --lateral unknown", _fly("--lateral", "sideways")),
        C("options", "fly --model without --estimator lstm", _fly("--model", "TMP/run/best.pt")),
        # campaign folders
        C("campaign", "--out is an existing file", _campaign(out="afile"),
          _write("afile", "keep me"), keep=("afile",)),
        C("campaign", "--out below a regular file", _campaign(out="afile3/c"),
          _write("afile3", "keep me"), keep=("afile3",)),
        C("campaign", "--out is read-only (not testable as root, who may write anyway)",
          _campaign(out="ro/c"), _readonly, needs_user=True),
        C("campaign", "rerun into a finished campaign without --resume", _campaign(out="camp"),
          keep=("camp/cases.nc", "camp/summary.json")),
        C("campaign", "--resume of a folder that does not exist",
          _campaign("--resume", out="never")),
        C("campaign", "--resume with a corrupt shard (truncated)",
          _campaign("--resume", *SAME, out="c_corrupt"), _copy_camp("c_corrupt", _corrupt_shard),
          warns="set aside as"),
        C("campaign", "--resume with a malformed config.json",
          _campaign("--resume", *SAME, out="c_badcfg"), _copy_camp("c_badcfg", _bad_config)),
        C("campaign", "--resume with other options than the folder's",
          _campaign("--resume", *SAME, "--seed", "5", out="c_other"), _copy_camp("c_other"),
          keep=("c_other/cases.nc",)),
        C("campaign", "--resume of a finished campaign keeps its summary",
          _campaign("--resume", *SAME, out="c_done"), _copy_camp("c_done"),
          keep=("c_done/summary.json", "c_done/cases.nc"), succeeds=True),
        # training
        C("train", "a cases.nc passed as --dataset", _cmd(
            "train", "--dataset", "TMP/camp/cases.nc", "--out", "TMP/t1", "--no-progress")),
        C("train", "--epochs 0", _cmd("train", "--dataset", "TMP/ds.nc", "--epochs", "0",
                                      "--out", "TMP/t2", "--no-progress")),
        C("train", "--dataset that does not exist", _cmd("train", "--dataset", "TMP/none.nc")),
        C("train", "--dataset that is a text file",
          _cmd("train", "--dataset", "TMP/text.nc", "--out", "TMP/t3"),
          _write("text.nc", "not netcdf\n")),
        C("train", "--n-train larger than the data set", _cmd(
            "train", "--dataset", "TMP/ds.nc", "--n-train", "5000", "--out", "TMP/t4")),
        C("train", "--preset unknown", _cmd("train", "--dataset", "TMP/ds.nc", "--preset", "x")),
        C("train", "into a folder with a run, without --resume", _cmd(
            "train", "--dataset", "TMP/ds.nc", "--out", "TMP/run", "--no-progress"),
          keep=("run/last.pt", "run/best.pt")),
        C("train", "--resume with other options", _cmd(
            "train", "--dataset", "TMP/ds.nc", "--out", "TMP/run", "--resume", "--seed", "3",
            "--n-train", "24", "--n-val", "8", "--no-progress"),
          keep=("run/last.pt", "run/best.pt")),
        C("train", "--resume with best.pt but no last.pt", _cmd(
            "train", "--dataset", "TMP/ds.nc", "--out", "TMP/run_b", "--resume",
            "--no-progress"), _only_best, keep=("run_b/best.pt",)),
        C("train", "--out is an existing file", _cmd(
            "train", "--dataset", "TMP/ds.nc", "--out", "TMP/afile2"),
          _write("afile2", "keep me"), keep=("afile2",)),
        C("train", "--init-model that is a text file", _cmd(
            "train", "--dataset", "TMP/ds.nc", "--init-model", "TMP/text.pt", "--out", "TMP/t5"),
          _write("text.pt", "hello\n")),
        C("train", "dataset from a campaign without --save-dataset",
          _cmd("dataset", "--from-campaign", "TMP/c_plain"), _plain_campaign),
        C("train", "dataset --from-campaign with no cases.nc",
          _cmd("dataset", "--from-campaign", "TMP/emptydir2"),
          lambda tmp: (tmp / "emptydir2").mkdir()),
        # checkpoints
        C("model", "text file as --model", _fly("--estimator", "lstm", "--model", "TMP/text.pt"),
          _write("text.pt", "hello\n")),
        C("model", "truncated checkpoint", _fly("--estimator", "lstm", "--model", "TMP/cut.pt"),
          _truncated_pt),
        C("model", "an unrelated torch model",
          _fly("--estimator", "lstm", "--model", "TMP/linear.pt")),
        C("model", "--model that does not exist",
          _fly("--estimator", "lstm", "--model", "TMP/none.pt")),
        C("model", "--model that is a folder", _fly("--estimator", "lstm", "--model", "TMP/run")),
        C("model", "evaluate-density with a truncated checkpoint", _cmd(
            "evaluate-density", "--model", "TMP/cut.pt", "--dataset", "TMP/ds.nc"),
          _truncated_pt),
        C("model", "evaluate-density --subset unknown", _cmd(
            "evaluate-density", "--model", "TMP/run/best.pt", "--dataset", "TMP/ds.nc",
            "--subset", "some")),
        C("model", "evaluate-density with a cases.nc as --dataset", _cmd(
            "evaluate-density", "--model", "TMP/run/best.pt", "--dataset", "TMP/camp/cases.nc")),
        # reports and studies
        C("report", "compare a folder without cases.nc", _cmd("compare", "TMP/emptydir3"),
          lambda tmp: (tmp / "emptydir3").mkdir()),
        C("report", "compare a corrupt cases.nc", _cmd("compare", "TMP/c_cut", "--out", "TMP/r"),
          _copy_camp("c_cut", lambda d: (d / "cases.nc").write_bytes(b"\x89HDF\r\n"))),
        C("report", "curriculum --preset unknown", _cmd("curriculum", "--preset", "x")),
        C("report", "reproduce --backend unknown", _cmd("reproduce", "--backend", "cloud")),
        C("report", "curriculum --device unknown",
          _cmd("curriculum", "--device", "tpu", "--out", "TMP/cur")),
    ]


def _digest(p: Path) -> str | None:
    return hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None


def verdict(c: Case, proc: subprocess.CompletedProcess, before: dict, after: dict,
            tmp: Path) -> str:
    text = proc.stdout + proc.stderr
    if "Traceback (most recent call last)" in text:
        return "TRACEBACK"
    if any(before[k] != after[k] for k in before):
        return "LOST"
    if any((tmp / a).exists() for a in c.absent):
        return "LEFT BEHIND"
    if c.succeeds and proc.returncode != 0:
        return "FAILED"
    if proc.returncode == 0:
        if c.succeeds:
            return "ok"
        return "warned" if c.warns and c.warns in proc.stderr else "ACCEPTED"
    return "ok"


def last_line(proc: subprocess.CompletedProcess) -> str:
    lines = [ln.strip(" │╭╰─") for ln in proc.stderr.strip().splitlines() if ln.strip(" │╭╰─")]
    msg = " ".join(lines[-3:]) if lines and lines[-1].startswith("Try") else (
        lines[-1] if lines else proc.stdout.strip().splitlines()[-1:] or [""])
    if isinstance(msg, list):
        msg = msg[0] if msg else ""
    return msg.replace("|", "\\|")[:240]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="write the markdown table here")
    ap.add_argument("-k", default="", help="only the inputs whose description contains this")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="rhoguide-bad-"))
    t0 = time.perf_counter()
    try:
        build_fixtures(tmp)
        have_gram = (tmp / "LAT60N.txt.gz").exists()
        rows = []
        for i, c in enumerate(cases(), 1):
            if args.k and args.k not in c.what:
                continue
            if c.needs_gram and not have_gram:
                rows.append((i, c, None, "skipped (no MarsGRAM samples)", ""))
                continue
            if c.needs_user and os.geteuid() == 0:
                rows.append((i, c, None, "skipped (running as root)", ""))
                continue
            c.setup(tmp)
            before = {k: _digest(tmp / k) for k in c.keep}
            try:
                proc = _run(c.argv(tmp), tmp, timeout=300)
            except subprocess.TimeoutExpired:
                rows.append((i, c, None, "TIMEOUT", "no result after 300 s"))
                print(f"{i:3d} TIMEOUT   {c.what}", flush=True)
                continue
            after = {k: _digest(tmp / k) for k in c.keep}
            v = verdict(c, proc, before, after, tmp)
            msg = last_line(proc)
            if v == "warned":  # the warning itself, not the source line Python prints after it
                msg = next((ln.strip() for ln in proc.stderr.splitlines() if c.warns in ln),
                           msg).replace("|", "\\|")[:240]
            rows.append((i, c, proc.returncode, v, msg))
            print(f"{i:3d} {v:9s} rc={proc.returncode:<4} {c.what}: {msg}", flush=True)
    finally:
        os.chmod(tmp / "ro", 0o755) if (tmp / "ro").exists() else None
        shutil.rmtree(tmp, ignore_errors=True)
    counts: dict[str, int] = {}
    for r in rows:
        counts[r[3]] = counts.get(r[3], 0) + 1
    summary = f"{len(rows)} inputs, {time.perf_counter() - t0:.0f} s: " + ", ".join(
        f"{k} {v}" for k, v in sorted(counts.items()))
    print(summary)
    if args.out:
        lines = ["| # | kind | input | exit | verdict | message (last line on stderr) |",
                 "|---|---|---|---|---|---|"]
        for i, c, rc, v, msg in rows:
            lines.append(f"| {i} | {c.kind} | {c.what} | {'' if rc is None else rc} | {v} | "
                         f"{msg} |")
        args.out.write_text("\n".join(lines) + "\n\n" + summary + "\n")
    print(json.dumps(counts))
    return 0 if all(k in ("ok", "warned") or k.startswith("skipped") for k in counts) else 1


if __name__ == "__main__":
    sys.exit(main())
