"""``prgcn study NAME``: the paper's comparison tables, rerun on our data with the engine.

A study is data (:class:`Study`): a list of :class:`Variant` (a name, a ``model`` section with
its ``model.type``, the paper's number per paper metric), a shared base configuration (data,
budget, evaluation), the metrics of the paper's table (``paper_metrics``) and the metric that
ranks the rows (``primary_metric``, ADD(-S) AUC: :data:`PRIMARY_METRIC`). :func:`run_study`
trains every (variant, seed) as one ordinary engine run
(:func:`~prgcn_modules.engine.train.run_training`) in ``STUDY_DIR/VARIANT/seed-S/``, records its
evaluation in ``study-result.json`` (atomic), and writes ``STUDY_DIR/table.md`` and
``table.json`` in the shape of the paper's table: ours on the ranking metric and on each of the
paper's metrics, the paper's numbers beside them.

- Rerunning the same command skips finished runs and resumes an interrupted one from its last
  checkpoint (``resume="auto"``); a finished run made with another configuration is refused
  (use another ``--out``).
- Several seeds: each cell is the mean over seeds ± the sample standard deviation (ddof 1). A
  variant is **better** or **worse** than its reference when the difference of the means is
  larger than twice its standard error, ``sqrt(s_a²/n_a + s_b²/n_b)``, a **tie** otherwise
  (:func:`compare_to_reference`); with one seed there is no spread, so no verdict. Every
  compared row also states the smallest difference its seeds can resolve and the seeds per row
  that would resolve 1 and 2 points (:func:`resolution`).
- A variant whose ADD(-S) < 0.1 d (:data:`LEARN_METRIC`) does not beat the trivial baseline
  (which every evaluation reports, :mod:`prgcn_modules.engine.baseline`) by more than
  :data:`LEARN_MARGIN` points (or its spread, if larger) "did not learn"; when no variant
  learnt, the table says so instead of ranking them.
- A variant whose model type is not registered (or that needs an evaluation option this version
  lacks) is a row "not run: ..." — never silently left out.
- Scene models (and object models on a segmenter's masks) also record the found rate and the
  segmentation's mean IoU (:class:`RunRecord`).

The studies (:data:`STUDIES`), numbered as in the paper: ``generalization`` (Table 6,
YCB-Video), ``ablation`` (Table 5, Linemod), ``segmentation`` (Table 7, YCB-Video),
``prn-loss`` (Table 8, YCB-Video). docs/studies.md explains the tables.
"""


from __future__ import annotations

from .study_catalogue import (
    DEFAULT_BUDGET_S,
    DEFAULT_SEEDS,
    LEARN_MARGIN,
    LEARN_METRIC,
    METRIC_TITLES,
    PAPER_LABEL,
    PRIMARY_METRIC,
    RESOLVE_POINTS,
    STUDIES,
    STUDY_BASE_CONFIG,
    Study,
    Variant,
    get_study,
    parse_seeds,
    select_variants,
)
from .study_numbers import (
    compare_to_reference,
    has_learnt,
    resolution,
    seeds_needed,
    spread_of,
    standard_error,
)
from .study_run import StudyResult, run_study, scoped_overrides
from .study_table import RunRecord, build_table, describe_studies, format_table_markdown

__all__ = [
    "LEARN_MARGIN",
    "LEARN_METRIC",
    "PAPER_LABEL",
    "PRIMARY_METRIC",
    "RESOLVE_POINTS",
    "METRIC_TITLES",
    "Variant",
    "Study",
    "STUDIES",
    "STUDY_BASE_CONFIG",
    "DEFAULT_BUDGET_S",
    "DEFAULT_SEEDS",
    "RunRecord",
    "StudyResult",
    "get_study",
    "parse_seeds",
    "select_variants",
    "scoped_overrides",
    "spread_of",
    "standard_error",
    "compare_to_reference",
    "seeds_needed",
    "resolution",
    "has_learnt",
    "build_table",
    "format_table_markdown",
    "run_study",
    "describe_studies",
]

