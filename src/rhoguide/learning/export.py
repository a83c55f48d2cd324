"""Model hand-off: a trained density LSTM as a NumPy archive (``.npz``) that flies without torch.

The archive holds every tensor of the checkpoint's ``state_dict`` under its own name and dtype
(``state/<name>``: the LSTM and head weights in float32, the normaliser, the reference trend,
the spread head and the calibrated band multipliers ``spread_q68``/``spread_q95`` in float64),
plus one JSON document (``meta``) with the model config (input spec and baseline mode), the
model's training metadata (training config, history, split, versions, the band calibration)
and where it came from (the source file's name and SHA-256). ``NumpyLSTMStepper`` reads a
:class:`ModelArrays` and nothing else, so a ``.pt`` and its export fly bit for bit the same.

Only plain arrays are stored (``allow_pickle=False`` on load): an archive cannot run code. The
ONNX export of the same network is :mod:`rhoguide.learning.onnx_export`.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rhoguide._io import atomic_path, dumps_strict
from rhoguide.errors import ConfigError
from rhoguide.learning.spec import ModelConfig

NPZ_FORMAT = "rhoguide-density-lstm-npz"
NPZ_VERSION = 1
_STATE = "state/"
#: checkpoint entries that only training needs (resuming), left out of an export
_TRAINING_ONLY = ("optimizer_state", "scheduler_state", "rng_state", "state_dict")


@dataclass(frozen=True)
class ModelArrays:
    """A trained density LSTM as plain NumPy arrays: all that NumPy inference needs.

    Attributes:
        config: the architecture, input spec (``inputs``) and baseline mode (``baseline``).
        state: the torch ``state_dict`` as arrays, same names and dtypes
            (``lstms.0.weight_ih_l0``, ``head.weight``, ``feature_mean``, ``spread_q68``...).
        meta: the model's metadata (JSON values): training config, history, epoch, split,
            versions, ``spread_calibration``, and for an export its ``source``.
    """

    config: ModelConfig
    state: Mapping[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        need = ["feature_mean", "feature_std", "target_mean", "target_std", "head.weight",
                "head.bias"]
        for i in range(self.config.layers):
            need += [f"lstms.{i}.{w}_l0" for w in ("weight_ih", "weight_hh", "bias_ih",
                                                   "bias_hh")]
        if self.config.needs_reference:
            need.append("reference")
        if self.config.spread:
            need += ["spread_head.weight", "spread_head.bias", "spread_q68", "spread_q95"]
        missing = [k for k in need if k not in self.state]
        if missing:
            raise ConfigError(f"model arrays lack {', '.join(missing)} (model_config "
                              f"{asdict(self.config)})")

    @property
    def reference(self) -> np.ndarray | None:
        """The fitted reference trend m(h) (float64), or None for a model without one."""
        return (np.asarray(self.state["reference"], np.float64)
                if self.config.needs_reference else None)

    def to_torch(self) -> Any:
        """The same network as a torch ``DensityLSTM`` in eval mode (imports torch)."""
        import torch

        from rhoguide.learning.model import DensityLSTM

        model = DensityLSTM(**asdict(self.config))
        model.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in self.state.items()})
        model.eval()
        return model


def arrays_from_model(model: Any, meta: Mapping[str, Any] | None = None) -> ModelArrays:
    """The arrays of a torch ``DensityLSTM`` (its ``state_dict``, copied) and ``meta``."""
    state = {k: v.detach().cpu().numpy().copy() for k, v in model.state_dict().items()}
    return ModelArrays(model.config, state, dict(meta or {}))


def _json_meta(meta: Mapping[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """The JSON-representable entries of ``meta`` (strict JSON) and the names left out."""
    kept: dict[str, Any] = {}
    dropped: list[str] = []
    for k, v in meta.items():
        if k in _TRAINING_ONLY:
            continue
        try:
            dumps_strict(v)
        except (TypeError, ValueError):
            dropped.append(str(k))
            continue
        kept[str(k)] = v
    return kept, dropped


def sha256_file(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def save_npz(path: str | os.PathLike[str], arrays: ModelArrays) -> Path:
    """Write ``arrays`` as a ``.npz`` atomically (temporary file in the same folder, then
    ``os.replace``; the mode follows the umask). Non-JSON metadata entries are left out and
    named in ``meta["dropped_meta"]``."""
    final = Path(path)
    meta, dropped = _json_meta(arrays.meta)
    if dropped:
        meta["dropped_meta"] = dropped
    import rhoguide

    doc = {"format": NPZ_FORMAT, "format_version": NPZ_VERSION,
           "model_config": asdict(arrays.config), "exported_by": rhoguide.__version__,
           "meta": meta}
    payload = {_STATE + k: np.asarray(v) for k, v in arrays.state.items()}
    payload["meta"] = np.array(dumps_strict(doc))
    with atomic_path(final) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **payload)
    return final


def load_npz(path: str | os.PathLike[str]) -> ModelArrays:
    """Read an archive written by :func:`save_npz` (no torch, no pickles); a file that is
    not one raises ``ConfigError`` naming it."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"LSTM model not found: {p}")
    try:
        with np.load(p, allow_pickle=False) as z:
            doc = json.loads(str(z["meta"][()]))
            state = {k[len(_STATE):]: z[k] for k in z.files if k.startswith(_STATE)}
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError,
            json.JSONDecodeError) as exc:
        raise ConfigError(f"{p} cannot be read as an exported rhoguide model "
                          f"({type(exc).__name__}: {str(exc)[:160]}); truncated, or not a "
                          "`rhoguide export --format npz` file") from None
    if not isinstance(doc, dict) or doc.get("format") != NPZ_FORMAT:
        raise ConfigError(f"{p} is not an exported rhoguide density-LSTM (format "
                          f"{doc.get('format') if isinstance(doc, dict) else None!r}, "
                          f"expected {NPZ_FORMAT!r})")
    version = doc.get("format_version")
    if not isinstance(version, int) or not 1 <= version <= NPZ_VERSION:
        raise ConfigError(f"{p}: format_version = {version!r}, this rhoguide reads 1.."
                          f"{NPZ_VERSION} (export it again with this version)")
    try:
        config = ModelConfig(**doc["model_config"])
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"{p}: a damaged model_config ({exc})") from None
    try:
        return ModelArrays(config, state, dict(doc.get("meta", {})))
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None


def is_npz(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` names an exported archive (by its ``.npz`` suffix)."""
    return Path(path).suffix.lower() == ".npz"


def load_model_arrays(path: str | os.PathLike[str]) -> ModelArrays:
    """The arrays of a ``.npz`` export (no torch) or of a torch checkpoint (imports torch)."""
    if is_npz(path):
        return load_npz(path)
    from rhoguide.learning.model import load_checkpoint

    model, meta = load_checkpoint(path)
    return arrays_from_model(model, meta)


def export_npz(checkpoint: str | os.PathLike[str], out: str | os.PathLike[str]) -> Path:
    """Export a torch checkpoint to a ``.npz`` at ``out``; its meta records the source file's
    name and SHA-256 (``meta["source"]``)."""
    src = Path(checkpoint)
    if is_npz(src):
        raise ConfigError(f"--model = {str(src)!r} is already an npz export; give the torch "
                          "checkpoint (.pt) it came from")
    arrays = load_model_arrays(src)
    meta = dict(arrays.meta)
    meta["source"] = {"file": src.name, "sha256": sha256_file(src)}
    return save_npz(out, ModelArrays(arrays.config, arrays.state, meta))

