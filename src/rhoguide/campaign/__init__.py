"""Monte Carlo campaigns: dispersions, seeds, executors (processes, Dask), sharded storage.

Public API::

    from rhoguide.campaign import CampaignConfig, run_campaign
    res = run_campaign(CampaignConfig(estimator="oracle", cases=200), "out/oracle", workers=4)
    res.summary["mean_km"], res.dataset["miss_m"]

Any single case can be re-flown from ``(config, case_index)``: see :func:`draw`.
"""

from __future__ import annotations

from rhoguide.campaign.dispersions import (
    CaseParams,
    DispersionSpec,
    draw,
    draw_many,
    parse_dispersions,
    truth_table,
)
from rhoguide.campaign.executors import BACKENDS, CampaignInterrupted, ChunkFailed, execute
from rhoguide.campaign.runner import (
    TARGET_ALTITUDES,
    CampaignConfig,
    CampaignResult,
    ChunkTask,
    chunk_tasks,
    params_dataset,
    result_to_dataset,
    run_campaign,
    run_chunk,
    truth_site,
)
from rhoguide.campaign.storage import check_resume, finished_chunks, merge, write_shard

__all__ = [
    "BACKENDS",
    "TARGET_ALTITUDES",
    "CampaignConfig",
    "CampaignInterrupted",
    "CampaignResult",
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
