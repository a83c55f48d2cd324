"""Monte Carlo campaigns: dispersions, seeds, executors (processes, Dask), sharded storage.

Public API::

    from rhoguide.campaign import CampaignConfig, run_campaign
    res = run_campaign(CampaignConfig(estimator="oracle", cases=200), "out/oracle", workers=4)
    res.summary["mean_km"], res.dataset["miss_m"]

Any single case can be re-flown from ``(config, case_index)``: see :func:`draw`.

This package shares its name with the public function ``rhoguide.campaign(...)``
(``rhoguide.api.campaign``): the package module is callable and calling it runs that
function, so ``rhoguide.campaign(estimator=..., cases=...)`` works whether or not the package
was imported first. The call reaches the API layer by name at call time only (no import of a
higher layer at import time).
"""

from __future__ import annotations

import importlib as _importlib
import sys as _sys
import types as _types
from typing import Any as _Any

from rhoguide.campaign.config import CampaignConfig
from rhoguide.campaign.dispersions import (
    CaseParams,
    DispersionSpec,
    draw,
    draw_many,
    parse_dispersions,
    truth_table,
)
from rhoguide.campaign.executors import BACKENDS, CampaignInterrupted, ChunkFailed, execute
from rhoguide.campaign.runner import CampaignRun, ChunkTask, chunk_tasks, run_campaign, run_chunk
from rhoguide.campaign.schema import TARGET_ALTITUDES, params_dataset, result_to_dataset
from rhoguide.campaign.storage import check_resume, finished_chunks, merge, write_shard
from rhoguide.campaign.truth import truth_site

__all__ = [
    "BACKENDS",
    "TARGET_ALTITUDES",
    "CampaignConfig",
    "CampaignInterrupted",
    "CampaignRun",
    "CaseParams",
    "ChunkFailed",
    "ChunkTask",
    "DispersionSpec",
    "check_resume",
    "chunk_tasks",
    "draw",
    "draw_many",
    "execute",
    "finished_chunks",
    "merge",
    "params_dataset",
    "parse_dispersions",
    "result_to_dataset",
    "run_campaign",
    "run_chunk",
    "truth_site",
    "truth_table",
    "write_shard",
]


class _CallablePackage(_types.ModuleType):
    """The ``rhoguide.campaign`` package, callable as ``rhoguide.api.campaign``."""

    def __call__(self, *args: _Any, **kwargs: _Any) -> _Any:
        return _importlib.import_module("rhoguide.api").campaign(*args, **kwargs)


_sys.modules[__name__].__class__ = _CallablePackage
