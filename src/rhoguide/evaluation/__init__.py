"""Evaluation: statistics, tables, figures and reports from stored campaign results only.

Nothing here simulates: it reads what campaigns stored (their statistics are
``campaign.summary``'s, re-exported here) and draws figures, the learning stage's among them.

The figure functions are loaded on first use (``__getattr__``): importing this package, or any
of its table and report modules, does not import matplotlib, which costs about a second at
every campaign's end (its summary reads ``Summary``) and in every worker that reads one.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from rhoguide.campaign.summary import (
    EDL_FIELDS,
    IMPLAUSIBLE_MEAN_KM,
    DeployBox,
    Summary,
    curriculum_converged,
    edl_statistics,
    implausible,
    landed_mask,
    load_results,
    relative_change,
    status_counts,
    status_names,
    stopping_rule,
    summarize,
    summarize_all,
)
from rhoguide.evaluation.paper import (
    SOURCE,
    TABLE7_NOISELESS,
    TABLE9_NOISY,
    PaperStats,
    method_label,
    paper_table,
)
from rhoguide.evaluation.report import (
    ReportSection,
    environment_info,
    write_environment,
    write_report,
)
from rhoguide.evaluation.tables import comparison_table, edl_table, write_table_csv

if TYPE_CHECKING:
    from rhoguide.evaluation.figures import (
        exponential_density,
        plot_curriculum,
        plot_density_error,
        plot_density_profiles,
        plot_flight,
        plot_loss_curves,
        plot_miss_scatter,
        plot_range_histogram,
    )

#: Names re-exported from ``rhoguide.evaluation.figures``, imported when first asked for.
_FIGURES = frozenset({
    "exponential_density", "plot_curriculum", "plot_density_error", "plot_density_profiles",
    "plot_flight", "plot_loss_curves", "plot_miss_scatter", "plot_range_histogram",
})


def __getattr__(name: str) -> Any:
    if name in _FIGURES:
        from rhoguide.evaluation import figures

        return getattr(figures, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = [
    "EDL_FIELDS",
    "IMPLAUSIBLE_MEAN_KM",
    "SOURCE",
    "TABLE7_NOISELESS",
    "TABLE9_NOISY",
    "PaperStats",
    "DeployBox",
    "ReportSection",
    "Summary",
    "comparison_table",
    "curriculum_converged",
    "edl_statistics",
    "edl_table",
    "environment_info",
    "exponential_density",
    "implausible",
    "landed_mask",
    "load_results",
    "method_label",
    "paper_table",
    "plot_curriculum",
    "plot_density_error",
    "plot_density_profiles",
    "plot_flight",
    "plot_loss_curves",
    "plot_miss_scatter",
    "plot_range_histogram",
    "relative_change",
    "status_counts",
    "status_names",
    "stopping_rule",
    "summarize",
    "summarize_all",
    "write_environment",
    "write_report",
    "write_table_csv",
]
