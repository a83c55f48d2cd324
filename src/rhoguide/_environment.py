"""The environment record written beside every result (``environment.json``): package
versions, git commit, command line, platform. Plain helpers; imports no other package module
except ``_io``, and no heavy package (versions come from the installed metadata, so torch is
not imported to read its version)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

#: Distributions whose versions the record holds.
PACKAGES: tuple[str, ...] = ("rhoguide", "numpy", "scipy", "numba", "torch", "xarray",
                             "h5netcdf", "h5py", "matplotlib", "typer", "rich", "dask",
                             "distributed")
#: File name of the record in a result directory.
ENVIRONMENT_FILE = "environment.json"


def package_version(name: str) -> str | None:
    """Installed version of distribution ``name`` (None when it is not installed)."""
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def git_commit(path: str | os.PathLike[str] | None = None) -> dict[str, Any] | None:
    """``{"commit": sha, "dirty": bool}`` of the git checkout holding the rhoguide sources
    (or ``path``), None when they are not in a git checkout or git is unavailable."""
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        sha = subprocess.run(["git", "-C", str(where), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(where), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": sha, "dirty": bool(dirty)} if sha else None


def environment_info(command: list[str] | None = None) -> dict[str, Any]:
    """Versions and machine: ``python``, one key per :data:`PACKAGES` entry (None if not
    installed), ``platform``, ``machine``, ``device`` (the CUDA device name when torch is
    already imported and sees one, else "cpu"), ``torch_threads`` (torch's intra-op threads, when
    torch is already imported), ``git`` (:func:`git_commit`), ``command``
    (the command line, default ``sys.argv``) and ``cwd``."""
    info: dict[str, Any] = {"python": sys.version.split()[0]}
    info.update({name: package_version(name) for name in PACKAGES})
    info.update(platform=platform.platform(), machine=platform.machine(), device="cpu")
    torch = sys.modules.get("torch")
    if torch is not None:
        info["torch_threads"] = int(torch.get_num_threads())
        try:
            if torch.cuda.is_available():
                info["device"] = torch.cuda.get_device_name(0)
        except Exception:  # noqa: BLE001 - a broken CUDA setup still means CPU here
            pass
    info["git"] = git_commit()
    info["command"] = list(sys.argv if command is None else command)
    info["cwd"] = os.getcwd()
    return info


def write_environment(path: str | os.PathLike[str], command: list[str] | None = None) -> Path:
    """Write :func:`environment_info` as strict JSON to ``path`` (a file, or a directory that
    receives ``environment.json``) and return the file's path."""
    from rhoguide._io import write_json_atomic

    out = Path(path)
    if out.is_dir():
        out = out / ENVIRONMENT_FILE
    return write_json_atomic(out, environment_info(command))
