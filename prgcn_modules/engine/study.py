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

import dataclasses
import fnmatch
import hashlib
import json
import math
import os
import platform
import re
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..io import atomic_write_text
from .config import EvalConfig, RunConfig, config_to_dict, load_config, save_config
from .demo import DEMO_CONFIG
from .runlog import format_seconds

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

LEARN_MARGIN = 5.0
"""Points (percent) by which a variant's :data:`LEARN_METRIC` must beat the trivial baseline's
to count as learnt (the margin of :func:`~prgcn_modules.engine.evaluate.compare_to_baseline`)."""

LEARN_METRIC = "add_or_adds_accuracy"
"""The metric the "did not learn" test reads, whatever the study's columns: ADD(-S) < 0.1 d,
as the engine's own verdict (ADD-S AUC is lenient: the trivial baseline scores high on it)."""

PRIMARY_METRIC = "add_or_adds_auc"
"""The metric that ranks the rows of every study (:attr:`Study.primary_metric`): ADD(-S) AUC,
which sees a wrong rotation (ADD-S AUC, the paper's YCB-Video metric, is lenient: it forgives a
symmetric-looking rotation, and the trivial baseline scores high on it)."""

PAPER_LABEL = "paper ({dataset}, different data and budget)"
"""How the paper's numbers are labelled in a table; ``{dataset}`` is the dataset of the paper's
table (:attr:`Study.paper_dataset`), see :attr:`Study.paper_label`."""

RESOLVE_POINTS = (1.0, 2.0)
"""The differences (points) for which a table states the seeds per row that would resolve them
(:func:`resolution`)."""

METRIC_TITLES = {
    "adds_auc": "ADD-S AUC",
    "adds_below": "ADD-S < 2 cm",
    "add_or_adds_accuracy": "ADD(-S)",
    "add_or_adds_auc": "ADD(-S) AUC",
    "adds_accuracy": "ADD-S",
    "add_accuracy": "ADD",
}
"""The report-row fields (:class:`prgcn_modules.report.ReportRow`) a study can tabulate, with
their column titles."""

DEFAULT_BUDGET_S = 240.0
"""Training seconds per (variant, seed) by default: the six generalization variants x three
seeds x (240 s + evaluation) fit in about 80 minutes on 2 CPU cores."""
DEFAULT_SEEDS = (0, 1, 2)
"""The seeds of a study by default (``--seeds 3``): three, so that the spread exists and the
standard error of a difference is not the spread of a single pair."""

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")
_RESULT_FILE = "study-result.json"
_RUN_REF = re.compile(r"\{run:([A-Za-z0-9_.+-]+)\}")


@dataclass(frozen=True)
class Variant:
    """One row of a study.

    Attributes:
        name: the row's id and its folder name (letters, digits, ``_ . + -``).
        label: the paper's row title.
        model: the ``model`` section of its runs (``type`` plus that model's keywords).
        paper: the paper's value per metric of the paper's table (:attr:`Study.paper_metrics`),
            in percent; a metric the paper does not report for this row is left out.
        reference: the variant it is compared with (None: the study's reference; its own name
            marks a reference row).
        eval: ``eval.*`` overrides of its evaluation; ``{run:VARIANT}`` in a string value is
            replaced by that variant's run folder of the same seed.
        reuse: evaluate the trained model of this earlier variant (same seed) instead of
            training (e.g. the same PR-GCN under other masks); None: train.
        settings: ``a.b=c`` overrides of this variant's runs (before the command line's),
            e.g. a smaller batch for a slower model.
    """

    name: str
    label: str
    model: Mapping[str, Any] = field(default_factory=dict)
    paper: Mapping[str, float | None] = field(default_factory=dict)
    reference: str | None = None
    eval: Mapping[str, Any] = field(default_factory=dict)
    reuse: str | None = None
    settings: tuple[str, ...] = ()


@dataclass(frozen=True)
class Study:
    """A paper table to rerun: its variants, the paper's metrics and the reference row.

    Attributes:
        name: the study's name (``prgcn study NAME``).
        title: the paper table's caption, shortened.
        paper_table: the paper's table, by the paper's numbering, and its dataset
            (``"Table 6 (YCB-Video)"``).
        paper_metrics: the metrics the paper's table reports (its columns, in its order); the
            ``paper`` values of the variants are on these.
        variants: the rows.
        reference: the row the others are compared with (a variant may name its own).
        description: one line for ``prgcn study --list``.
        paper_dataset: the dataset of the paper's table (in :attr:`paper_label`).
        primary_metric: the metric that ranks the rows (Δ and verdict), ours only:
            :data:`PRIMARY_METRIC` by default.
    """

    name: str
    title: str
    paper_table: str
    paper_metrics: tuple[str, ...]
    variants: tuple[Variant, ...]
    reference: str
    description: str = ""
    paper_dataset: str = "YCB-Video"
    primary_metric: str = PRIMARY_METRIC

    @property
    def metrics(self) -> tuple[str, ...]:
        """Our columns: the primary (ranking) metric, then each of the paper's metrics."""
        rest = [m for m in self.paper_metrics if m != self.primary_metric]
        return (self.primary_metric, *rest)

    @property
    def paper_label(self) -> str:
        """How the paper's numbers are labelled (:data:`PAPER_LABEL` with the dataset)."""
        return PAPER_LABEL.format(dataset=self.paper_dataset)

    def __post_init__(self) -> None:
        names = [v.name for v in self.variants]
        for index, variant in enumerate(self.variants):
            if not _NAME.match(variant.name):
                raise ConfigError(
                    f"study {self.name!r}: variant name {variant.name!r} must be letters, "
                    "digits and _ . + - (it names a folder)"
                )
            earlier = names[:index]
            needed = [variant.reuse] if variant.reuse else []
            needed += [m for value in variant.eval.values() for m in _RUN_REF.findall(str(value))]
            for other in needed:
                if other not in earlier:
                    raise ConfigError(
                        f"study {self.name!r}: variant {variant.name!r} needs {other!r}, which "
                        f"must be an earlier variant (earlier: {earlier})"
                    )
        if len(set(names)) != len(names):
            raise ConfigError(f"study {self.name!r}: duplicate variant names in {names}")
        if not self.paper_metrics:
            raise ConfigError(f"study {self.name!r}: paper_metrics names no metric")
        for metric in self.metrics:
            if metric not in METRIC_TITLES:
                raise ConfigError(
                    f"study {self.name!r}: unknown metric {metric!r}; known: {list(METRIC_TITLES)}"
                )
        for variant in self.variants:
            extra = sorted(set(variant.paper) - set(self.paper_metrics))
            if extra:
                raise ConfigError(
                    f"study {self.name!r}: variant {variant.name!r} has paper values for "
                    f"{extra}, which are not the paper's metrics {list(self.paper_metrics)}"
                )
        if self.reference not in names:
            raise ConfigError(f"study {self.name!r}: reference {self.reference!r} not in {names}")

    def variant(self, name: str) -> Variant:
        """The variant called ``name``; ConfigError listing the variants otherwise."""
        for variant in self.variants:
            if variant.name == name:
                return variant
        raise ConfigError(
            f"study {self.name!r} has no variant {name!r}; its variants: "
            + ", ".join(v.name for v in self.variants)
        )

    def reference_of(self, variant: Variant) -> str:
        """The name of the row ``variant`` is compared with."""
        return variant.reference or self.reference


# ---------------------------------------------------------------------------------------------
# the studies

# The demo's small PR-GCN (engine/demo.py: every choice measured to learn in a CPU budget).
_PRGCN = {"type": "prgcn", **DEMO_CONFIG["model"]}
# The DenseFusion-style host with CPU-sized PRN / MMF-GCN parts (the same M, k, d as _PRGCN).
# Its RGB branch is CPU-sized as the demo's: every crop resized to 32 x 32 (one encoder call
# per batch instead of one per crop size) and the PR-GCN texture encoder's widths (DenseFusion:
# 512 / 1024 / 256, 64, 64): 26 samples/s against 9 as DenseFusion's (2 cores, fp32).
# Its pose head is the CPU recipe's (docs/adapters.md, "The CPU recipe"): DenseFusion's
# per-point hypotheses learnt no rotation in the budget (ADD(-S) < 0.1 d 2.5 % after ~430
# steps); the host's features through the dense coordinate head, each point's colour beside
# them and the geometry centred in 0.1 m units reached 32.4 % against the baseline's 0 % in 320.
_DENSEFUSION = {
    "head": "coordinates",
    "colour_skip": True,
    "coordinate_weight": 10.0,
    "xyz_scale": 0.1,
    "texture_size": 32,
    "texture_pyramid_channels": 128,
    "texture_psp_channels": 256,
    "texture_up_channels": [128, 64],
    "num_refined": 128,
    "num_refined_samples": 64,
    "k": 16,
    "fused_channels": [256, 256],
    "prn_latent_channels": 512,
    "prn_fc_channels": 512,
    "prn_code_channels": 256,
}
_PVN3D: dict[str, Any] = {}  # PVN3DPoseConfig's defaults are CPU-sized (n_scene 2,048)
# A scene step (a whole 320 x 240 frame) costs several object steps, and scene evaluation
# clusters votes per frame: fewer frames per step and half the evaluation samples. fp32: bf16
# autocast of the PointNet++ branch runs (tested) but its speed on CPU is not measured.
_PVN3D_SETTINGS = ("train.batch_size=4", "eval.max_samples=160", "train.bf16=false")

STUDY_BASE_CONFIG: dict[str, Any] = {
    "data": DEMO_CONFIG["data"],
    "train": {
        **{k: v for k, v in DEMO_CONFIG["train"].items() if k != "val_samples"},
        "time_budget_s": DEFAULT_BUDGET_S,
        "val_samples": 0,
        "progress": False,
    },
    "eval": {"batch_size": 32, "max_samples": 320, "plots": False, "bop_csv": False},
}
"""The base of every study run: the demo's dataset and training recipe (engine/demo.py), a
per-run budget (:data:`DEFAULT_BUDGET_S`), a capped evaluation (320 samples, no plots, no BOP
CSV) and no validation curves."""

_YCB = ("adds_auc", "adds_below")  # the paper's YCB-Video columns: ADD-S AUC, ADD-S < 2 cm
STUDIES: dict[str, Study] = {
    study.name: study
    for study in (
        Study(
            name="generalization",
            title="Generalization of PRN and MMF-GCN to other frameworks",
            paper_table="Table 6 (YCB-Video)",
            paper_metrics=_YCB,
            reference="densefusion",
            description="six variants: DenseFusion-style and PVN3D-style hosts "
            "with and without PRN / MMF-GCN (paper: ADD-S AUC, ADD-S < 2 cm)",
            paper_dataset="YCB-Video",
            variants=(
                Variant(
                    "densefusion",
                    "DenseFusion",
                    {"type": "densefusion", **_DENSEFUSION},
                    {"adds_auc": 93.1, "adds_below": 96.8},
                ),
                Variant(
                    "densefusion+prn",
                    "DenseFusion w/ PRN",
                    {"type": "densefusion+prn", **_DENSEFUSION},
                    {"adds_auc": 94.1, "adds_below": 97.2},
                ),
                Variant(
                    "densefusion+mmfgcn",
                    "DenseFusion w/ MMF-GCN",
                    {"type": "densefusion+mmfgcn", **_DENSEFUSION},
                    {"adds_auc": 93.5, "adds_below": 97.2},
                ),
                Variant(
                    "densefusion+both",
                    "DenseFusion w/ PRN + MMF-GCN",
                    {"type": "densefusion+both", **_DENSEFUSION},
                    {"adds_auc": 94.9, "adds_below": 98.1},
                ),
                Variant(
                    "pvn3d",
                    "PVN3D",
                    {"type": "pvn3d", **_PVN3D},
                    {"adds_auc": 95.5, "adds_below": 97.6},
                    reference="pvn3d",
                    settings=_PVN3D_SETTINGS,
                ),
                Variant(
                    "pvn3d+mmfgcn",
                    "PVN3D w/ MMF-GCN",
                    {"type": "pvn3d+mmfgcn", **_PVN3D},
                    {"adds_auc": 96.2, "adds_below": 98.4},
                    reference="pvn3d",
                    settings=_PVN3D_SETTINGS,
                ),
            ),
        ),
        Study(
            name="ablation",
            title="Ablation of PRN and MMF-GCN",
            paper_table="Table 5 (Linemod)",
            paper_metrics=("add_or_adds_accuracy",),
            reference="dgcnn-baseline",
            description="the DGCNN baseline, + PRN, + MMF-GCN, the full PR-GCN "
            "(paper: ADD(-S) on Linemod)",
            paper_dataset="Linemod",
            variants=(
                Variant(
                    "dgcnn-baseline",
                    "baseline (DGCNN)",
                    {**_PRGCN, "type": "dgcnn-baseline", "use_prn": False},
                    {"add_or_adds_accuracy": 94.8},
                ),
                Variant(
                    "baseline+prn",
                    "baseline + PRN",
                    {**_PRGCN, "type": "dgcnn-baseline", "use_prn": True},
                    {"add_or_adds_accuracy": 96.8},
                ),
                Variant(
                    "baseline+mmfgcn",
                    "baseline + MMF-GCN",
                    {**_PRGCN, "use_prn": False},
                    {"add_or_adds_accuracy": 96.9},
                ),
                Variant(
                    "prgcn",
                    "PR-GCN (PRN + MMF-GCN)",
                    dict(_PRGCN),
                    {"add_or_adds_accuracy": 98.9},
                ),
            ),
        ),
        Study(
            name="prn-loss",
            title="PRN's loss: single- and multi-resolution",
            paper_table="Table 8 (YCB-Video)",
            paper_metrics=_YCB,
            reference="no-prn",
            description="without PRN, PRN-SR (Chamfer at the finest resolution only), "
            "PRN-MR (multi-resolution, the paper's) (paper: ADD-S AUC, ADD-S < 2 cm)",
            paper_dataset="YCB-Video",
            variants=(
                Variant(
                    "no-prn",
                    "w/o PRN",
                    {**_PRGCN, "use_prn": False},
                    {"adds_auc": 94.0, "adds_below": 97.1},
                ),
                Variant(
                    "prn-sr",
                    "PRN-SR",
                    {**_PRGCN, "single_resolution": True},
                    {"adds_auc": 94.6, "adds_below": 96.6},
                ),
                Variant(
                    "prn-mr",
                    "PRN-MR",
                    dict(_PRGCN),
                    {"adds_auc": 95.8, "adds_below": 98.5},
                ),
            ),
        ),
        Study(
            name="segmentation",
            title="The segmentation used: ground-truth masks against PVN3D's segmentation",
            paper_table="Table 7 (YCB-Video)",
            paper_metrics=_YCB,
            reference="prgcn-gt-masks",
            description="on our data: PR-GCN and DenseFusion evaluated with ground-truth "
            "masks and with masks from the PVN3D-style segmenter (paper: ADD-S AUC, "
            "ADD-S < 2 cm)",
            paper_dataset="YCB-Video",
            variants=(
                Variant(
                    "prgcn-gt-masks",
                    "PR-GCN, GT masks",
                    dict(_PRGCN),
                    {"adds_auc": 96.9, "adds_below": 99.9},
                ),
                Variant(
                    "densefusion-gt-masks",
                    "DenseFusion, GT masks",
                    {"type": "densefusion", **_DENSEFUSION},
                    {"adds_auc": 94.5, "adds_below": 98.1},
                    reference="densefusion-gt-masks",
                ),
                Variant(
                    "pvn3d-segmenter",
                    "PVN3D (the segmenter)",
                    {"type": "pvn3d", **_PVN3D},
                    {"adds_auc": 95.5, "adds_below": 97.6},
                    reference="pvn3d-segmenter",
                    settings=_PVN3D_SETTINGS,
                ),
                Variant(
                    "prgcn-pvn3d-masks",
                    "PR-GCN, PVN3D segmentation",
                    paper={"adds_auc": 95.8, "adds_below": 98.5},
                    reuse="prgcn-gt-masks",
                    eval={"masks": "segmenter:{run:pvn3d-segmenter}"},
                    reference="prgcn-gt-masks",
                ),
                Variant(
                    "densefusion-pvn3d-masks",
                    "DenseFusion, PVN3D segmentation",
                    paper={"adds_auc": 91.8, "adds_below": 92.8},
                    reuse="densefusion-gt-masks",
                    eval={"masks": "segmenter:{run:pvn3d-segmenter}"},
                    reference="densefusion-gt-masks",
                ),
            ),
        ),
    )
}
"""Every study of ``prgcn study``, by name."""


def get_study(name: str) -> Study:
    """The study called ``name``; ConfigError listing the known ones otherwise."""
    if isinstance(name, Study):
        return name
    if name not in STUDIES:
        import difflib

        close = difflib.get_close_matches(str(name), list(STUDIES), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(f"unknown study {name!r}{hint}; the studies: {', '.join(STUDIES)}")
    return STUDIES[name]


def parse_seeds(text: str | int | Sequence[int]) -> tuple[int, ...]:
    """``"0,1,2"`` → ``(0, 1, 2)``; ``"3"`` or ``3`` (a count) → ``(0, 1, 2)``.

    Raises:
        ConfigError: a count below 1, a negative or repeated seed, or not integers.
    """
    if isinstance(text, int) and not isinstance(text, bool):
        items: list[Any] = [text]
        count = True
    elif isinstance(text, str):
        items = [part.strip() for part in text.split(",") if part.strip()]
        count = "," not in text
    else:
        items, count = list(text), False
    try:
        values = [int(item) for item in items]
    except (TypeError, ValueError) as error:
        raise ConfigError(
            f"--seeds must be a count (3) or a comma-separated list of seeds (0,1,2); got {text!r}"
        ) from error
    if not values:
        raise ConfigError(f"--seeds must name at least one seed; got {text!r}")
    if count:
        if values[0] < 1:
            raise ConfigError(
                f"--seeds {values[0]}: a count of seeds must be >= 1 (for the one seed 0, "
                "write --seeds 1; for seeds 0 and 4, --seeds 0,4)"
            )
        return tuple(range(values[0]))
    if any(v < 0 for v in values) or len(set(values)) != len(values):
        raise ConfigError(f"--seeds must be distinct integers >= 0; got {text!r}")
    return tuple(values)


def select_variants(study: Study, names: str | Sequence[str] | None) -> tuple[Variant, ...]:
    """The study's variants named in ``names`` (comma-separated or a list; None: all), in the
    study's order, with the variants they reuse or refer to added."""
    if names is None:
        return study.variants
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    if not names:
        raise ConfigError(f"--variants names no variant; the variants: {_names(study)}")
    wanted = {study.variant(name).name for name in names}  # raises for an unknown name
    for variant in reversed(study.variants):
        if variant.name in wanted:
            if variant.reuse:
                wanted.add(variant.reuse)
            for value in variant.eval.values():
                wanted.update(_RUN_REF.findall(str(value)))
    return tuple(v for v in study.variants if v.name in wanted)


def _names(study: Study) -> str:
    return ", ".join(v.name for v in study.variants)


# ---------------------------------------------------------------------------------------------
# the numbers: spread, ties, learning


def spread_of(values: Sequence[float]) -> float | None:
    """Sample standard deviation (ddof 1) of the seeds' values; None for one seed."""
    values = [float(v) for v in values]
    return statistics.stdev(values) if len(values) > 1 else None


def standard_error(values: Sequence[float], reference: Sequence[float]) -> float | None:
    """Standard error of the difference of two means, ``sqrt(s_a²/n_a + s_b²/n_b)`` (``s``: the
    sample std over seeds, ``n``: the number of seeds); None when either side has one seed."""
    mine, theirs = spread_of(values), spread_of(reference)
    if mine is None or theirs is None:
        return None
    return math.sqrt(mine**2 / len(values) + theirs**2 / len(reference))


def compare_to_reference(values: Sequence[float], reference: Sequence[float]) -> tuple[float, str]:
    """``(difference of means, verdict)`` of a variant against its reference, in points.

    The verdict is ``"better"`` / ``"worse"`` when the difference is larger than twice its
    standard error (:func:`standard_error`; for many seeds, a 95 % interval of the difference
    that excludes zero, for few seeds a looser test than that), ``"tie"`` when it is not, and
    ``"no verdict (1 seed)"`` when either side has a single seed (no spread to judge by). More
    seeds shrink the standard error, so the rule gets sharper with them.
    """
    delta = statistics.fmean(values) - statistics.fmean(reference)
    se = standard_error(values, reference)
    if se is None:
        return delta, "no verdict (1 seed)"
    if abs(delta) <= 2.0 * se:
        return delta, "tie"
    return delta, "better" if delta > 0 else "worse"


def seeds_needed(spread: float, reference_spread: float, difference: float) -> int:
    """Seeds per row (the same number on both sides) for which :func:`compare_to_reference`'s
    ``2·se`` comes down to ``difference`` points, given the two sample stds:
    ``n ≥ 4·(s_a² + s_b²)/δ²``, rounded up, and at least 2 (one seed gives no verdict)."""
    if difference <= 0:
        raise ValueError(f"difference must be > 0 points; got {difference!r}")
    needed = 4.0 * (spread**2 + reference_spread**2) / difference**2
    return max(2, math.ceil(needed - 1e-9))  # 1e-9: 28.000000000004 is 28 seeds, not 29


def resolution(
    values: Sequence[float],
    reference: Sequence[float],
    differences: Sequence[float] = RESOLVE_POINTS,
) -> dict[str, Any] | None:
    """What a comparison's seeds can tell apart; None when either side has one seed.

    Returns:
        ``{"seeds": [n_a, n_b], "standard_error": se, "resolvable": 2·se`` (the smallest
        difference of means the verdict calls better or worse with these seeds and spreads)
        ``, "seeds_needed": {"1": n, "2": n}}`` (per difference in ``differences``, points:
        :func:`seeds_needed` from the measured spreads).
    """
    se = standard_error(values, reference)
    if se is None:
        return None
    mine, theirs = spread_of(values) or 0.0, spread_of(reference) or 0.0
    return {
        "seeds": [len(values), len(reference)],
        "standard_error": se,
        "resolvable": 2.0 * se,
        "seeds_needed": {f"{d:g}": seeds_needed(mine, theirs, d) for d in differences},
    }


def has_learnt(values: Sequence[float], baseline: Sequence[float]) -> bool:
    """True when the mean over seeds beats the trivial baseline's mean by more than
    :data:`LEARN_MARGIN` points and more than the variant's spread."""
    margin = max(LEARN_MARGIN, spread_of(values) or 0.0)
    return statistics.fmean(values) - statistics.fmean(baseline) > margin


# ---------------------------------------------------------------------------------------------
# running


@dataclass(frozen=True)
class RunRecord:
    """What one finished (variant, seed) run measured (``study-result.json``).

    ``found_rate`` (percent of the evaluated instances whose object the model found) and
    ``mask_iou`` (the segmentation's mean IoU over instances, percent) exist for a scene model
    and for an object model evaluated on a segmenter's masks (``eval.masks``); None otherwise,
    and in the files of older versions, which still load.
    """

    variant: str
    seed: int
    metrics: dict[str, float]  # the mean-over-objects row, percent
    baseline: dict[str, float]  # the trivial baseline's mean row, percent
    pooled: dict[str, float]  # the all-samples row, percent
    samples: int
    steps: int
    train_seconds: float
    seconds: float
    ended_by: str
    resumed_from: str | None
    fingerprint: str
    found_rate: float | None = None  # percent: 100 * (1 - missed / instances)
    mask_iou: float | None = None  # percent: mean IoU of the masks over the instances

    @classmethod
    def read(cls, path: Path) -> RunRecord:
        """The record in a ``study-result.json`` file (a field it lacks takes its default)."""
        data = json.loads(path.read_text(encoding="utf-8"))
        optional = {"found_rate", "mask_iou"}  # newer than the first files: default None
        names = [f.name for f in dataclasses.fields(cls)]
        return cls(**{name: data[name] for name in names if name in data or name not in optional})


@dataclass
class StudyResult:
    """What :func:`run_study` made: the table (as in ``table.json``) and the files."""

    table: dict[str, Any]
    markdown: Path
    json: Path
    records: dict[str, list[RunRecord]]
    trained: list[tuple[str, int]]  # (variant, seed) runs this call trained or resumed


def _registered_models() -> set[str]:
    from ..plugins import get_registry

    return set(get_registry("models").list())


def _unavailable(study: Study, variants: Sequence[Variant]) -> dict[str, str]:
    """``{variant: why it cannot run}`` for the variants this installation cannot run."""
    models = _registered_models()
    eval_keys = {f.name for f in dataclasses.fields(EvalConfig)}
    why: dict[str, str] = {}
    for variant in variants:
        source = study.variant(variant.reuse) if variant.reuse else variant
        model_type = source.model.get("type", "prgcn")
        missing_eval = sorted(set(variant.eval) - eval_keys)
        needed = [variant.reuse] if variant.reuse else []
        needed += [m for value in variant.eval.values() for m in _RUN_REF.findall(str(value))]
        blocked = [name for name in needed if name in why]
        if model_type not in models:
            why[variant.name] = f"not run: model type {model_type!r} not registered"
        elif missing_eval:
            why[variant.name] = (
                f"not run: eval.{missing_eval[0]} not supported by this version of the engine"
            )
        elif blocked:
            why[variant.name] = f"not run: needs {blocked[0]!r}, which is not run"
    return why


def _machine() -> str:
    import torch

    return (
        f"{platform.machine()} {platform.processor() or platform.system()}, "
        f"{os.cpu_count()} CPU cores, torch {torch.__version__} "
        f"({torch.get_num_threads()} threads)"
    )


def _fingerprint(config: RunConfig) -> str:
    data = config_to_dict(config)
    data.pop("output_dir", None)
    data.get("train", {}).pop("progress", None)
    text = json.dumps(data, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _substitute(value: Any, run_dirs: Mapping[str, Path]) -> Any:
    if isinstance(value, str):
        return _RUN_REF.sub(lambda m: str(run_dirs[m.group(1)]), value)
    return value


def _settings_of(study: Study, variant: Variant) -> list[str]:
    """The variant's own settings, after those of the variant whose model it reuses."""
    reused = study.variant(variant.reuse).settings if variant.reuse else ()
    return [*reused, *variant.settings]


def scoped_overrides(overrides: Sequence[str], *, variant: str, model_type: str) -> list[str]:
    """The ``--set`` overrides that apply to one variant.

    ``key=value`` applies to every variant; ``PATTERN:key=value`` only to the variants whose
    name or ``model.type`` matches the shell-style ``PATTERN`` (``densefusion*:model.k=8``,
    ``pvn3d:data.n_scene=1024``), since the model types take different ``model`` keys.
    """
    chosen = []
    for text in overrides:
        key = text.partition("=")[0]
        if ":" in key:
            pattern, _, rest = text.partition(":")
            if not pattern or not rest:
                raise ConfigError(
                    f"a scoped override must look like PATTERN:key.sub=value; got {text!r}"
                )
            if fnmatch.fnmatchcase(variant, pattern) or fnmatch.fnmatchcase(model_type, pattern):
                chosen.append(rest)
        else:
            chosen.append(text)
    return chosen


def _run_config(
    study: Study,
    variant: Variant,
    seed: int,
    run_dir: Path,
    *,
    study_dir: Path,
    base: Mapping[str, Any],
    overrides: Sequence[str],
) -> RunConfig:
    source = study.variant(variant.reuse) if variant.reuse else variant
    run_dirs = {v.name: study_dir / v.name / f"seed-{seed}" for v in study.variants}
    data = json.loads(json.dumps(base))
    data["model"] = dict(source.model)
    data["output_dir"] = str(run_dir)
    data.setdefault("train", {})["seed"] = seed
    data.setdefault("eval", {}).update(
        {key: _substitute(value, run_dirs) for key, value in variant.eval.items()}
    )
    model_type = str(source.model.get("type", "prgcn"))
    mine = scoped_overrides(
        [*_settings_of(study, variant), *overrides],
        variant=variant.name,
        model_type=model_type,
    )
    try:
        return load_config(None, base=data, overrides=mine)
    except ConfigError as error:
        raise ConfigError(f"study {study.name!r}, variant {variant.name!r}: {error}") from error


def _metrics(row: Any, names: Sequence[str]) -> dict[str, float]:
    return {name: float(getattr(row, name)) * 100.0 for name in names}


def _evaluate_reused(config: RunConfig, source_dir: Path, run_dir: Path, print_fn) -> Any:
    """Evaluate the trained model in ``source_dir`` with ``config``'s eval section."""
    from .evaluate import run_evaluation
    from .models import load_trained_model

    model, state, _trained = load_trained_model(source_dir / "model.pt")
    save_config(config, run_dir / "config.yaml")  # what this evaluation used
    return run_evaluation(
        model=model,
        objects=state["objects"],
        config=config,
        output_dir=run_dir / "eval",
        print_fn=print_fn,
    )


def _finding(config: RunConfig, evaluation: Any) -> tuple[float | None, float | None]:
    """``(found rate, mask IoU)`` in percent of one evaluation: for a scene model or an object
    model on a segmenter's masks (None, None for ground-truth masks, where nothing is found)."""
    from .config import segmenter_path
    from .models import registered_batch_kind

    iou = getattr(evaluation, "mask_iou", None)
    mask_iou = None if iou is None else float(iou) * 100.0
    scene = registered_batch_kind(config) == "scene"
    segmented = segmenter_path(getattr(config.eval, "masks", "gt")) is not None
    instances = len(evaluation.records)
    if not (scene or segmented) or instances == 0:
        return None, mask_iou
    missed = int(getattr(evaluation, "missed", 0) or 0)
    return 100.0 * (1.0 - missed / instances), mask_iou


def _progress_line(variant: str, seed: int, state: str, seconds: float | None = None) -> str:
    """One line per (variant, seed): ``variant  seed S  state  time``."""
    took = "" if seconds is None else f"  {format_seconds(seconds)}"
    return f"  {variant:<26} seed {seed:<3} {state}{took}"


def _state_of(run_dir: Path) -> str:
    if (run_dir / _RESULT_FILE).is_file():
        return "done"
    checkpoints = run_dir / "checkpoints"
    if checkpoints.is_dir() and any(checkpoints.iterdir()):
        return "interrupted (resumes)"
    return "pending"


def run_study(
    study: Study | str,
    *,
    study_dir: str | os.PathLike[str],
    seeds: str | int | Sequence[int] = DEFAULT_SEEDS,
    budget_s: float | None = None,
    variants: str | Sequence[str] | None = None,
    dataset: str | os.PathLike[str] | None = None,
    overrides: Sequence[str] = (),
    config_path: str | os.PathLike[str] | None = None,
    base: Mapping[str, Any] | None = None,
    print_fn: Callable[[str], None] = print,
    on_step_end: Callable[[str, int, Any], None] | None = None,
    quiet_runs: bool = True,
) -> StudyResult:
    """Train and evaluate every (variant, seed) of ``study``; write ``table.md``/``table.json``.

    Args:
        study: a :class:`Study` or a name in :data:`STUDIES`.
        study_dir: the study's folder; each run goes to ``STUDY_DIR/VARIANT/seed-S``.
        seeds: a count (``3`` → seeds 0, 1, 2) or the seeds (``"0,4"``); ``train.seed``.
        budget_s: training seconds per run (``train.time_budget_s``); None: the base's.
        variants: only these variants (comma-separated or a list), plus those they reuse.
        dataset: a BOP dataset folder (``data.root``); None: the generated dataset.
        overrides: ``a.b=c`` settings applied to every run after the study's own;
            ``PATTERN:a.b=c`` only to the variants it matches (:func:`scoped_overrides`).
        config_path: a YAML/JSON file merged over the base before the variants' settings.
        base: the base configuration (default :data:`STUDY_BASE_CONFIG`).
        on_step_end: ``callback(variant, seed, StepInfo)`` after every training step.
        quiet_runs: keep the runs' own output out of ``print_fn`` (progress lines only).

    Raises:
        ConfigError: an unknown study or variant, bad seeds, or a finished run in
            ``study_dir`` made with another configuration.
    """
    from .config import merge_into, read_config_file

    study = get_study(study)
    seeds = parse_seeds(seeds)
    chosen = select_variants(study, variants)
    if budget_s is not None and not (isinstance(budget_s, int | float) and budget_s >= 0):
        raise ConfigError(f"--budget must be a number of seconds >= 0; got {budget_s!r}")
    study_dir = Path(study_dir)
    base_data: dict[str, Any] = json.loads(json.dumps(base or STUDY_BASE_CONFIG))
    if config_path is not None:
        merge_into(base_data, read_config_file(config_path))
    if budget_s is not None:
        base_data.setdefault("train", {})["time_budget_s"] = float(budget_s)
    if dataset is not None:
        base_data.setdefault("data", {})["root"] = str(dataset)
    overrides = list(overrides)
    skipped = _unavailable(study, chosen)
    runnable = [v for v in chosen if v.name not in skipped]
    configs = {
        (v.name, s): _run_config(
            study,
            v,
            s,
            study_dir / v.name / f"seed-{s}",
            study_dir=study_dir,
            base=base_data,
            overrides=overrides,
        )
        for v in runnable
        for s in seeds
    }  # every config is checked before the first run starts
    run_talk = (lambda _text: None) if quiet_runs else print_fn
    print_fn(
        f"prgcn study {study.name}: {len(chosen)} variants x {len(seeds)} seeds "
        f"(seeds {', '.join(map(str, seeds))}) into {study_dir}"
    )
    for v in chosen:
        for s in seeds:
            state = skipped.get(v.name) or _state_of(study_dir / v.name / f"seed-{s}")
            print_fn(_progress_line(v.name, s, state))
    records: dict[str, list[RunRecord]] = {v.name: [] for v in chosen}
    trained: list[tuple[str, int]] = []
    for variant in runnable:
        for seed in seeds:
            run_dir = study_dir / variant.name / f"seed-{seed}"
            config = configs[(variant.name, seed)]
            fingerprint = _fingerprint(config)
            result_path = run_dir / _RESULT_FILE
            if result_path.is_file():
                record = RunRecord.read(result_path)
                if record.fingerprint != fingerprint:
                    raise ConfigError(
                        f"{result_path} was made with another configuration than this study "
                        "run's (budget, data, seeds or --set changed): choose another --out, "
                        f"or delete {run_dir} to rerun it"
                    )
                records[variant.name].append(record)
                print_fn(_progress_line(variant.name, seed, "done (kept)", record.seconds))
                continue
            state = _state_of(run_dir)
            resuming = state.startswith("interrupted")
            print_fn(_progress_line(variant.name, seed, "resuming" if resuming else "training"))
            started = time.perf_counter()
            if variant.reuse:
                evaluation = _evaluate_reused(
                    config, study_dir / variant.reuse / f"seed-{seed}", run_dir, run_talk
                )
                steps = 0
                train_seconds, ended_by, resumed = 0.0, "evaluation only", None
            else:
                from .train import run_training

                hooks = (
                    [lambda info, _v=variant.name, _s=seed: on_step_end(_v, _s, info)]
                    if on_step_end is not None
                    else []
                )
                summary, evaluation = run_training(
                    config,
                    resume="auto",
                    command=["prgcn", "study", study.name, variant.name, f"seed={seed}"],
                    print_fn=run_talk,
                    on_step_end=hooks,
                )
                trained.append((variant.name, seed))
                steps = summary.global_step
                train_seconds, ended_by = summary.seconds, summary.ended_by
                resumed = None if summary.resumed_from is None else str(summary.resumed_from)
            if evaluation is None:
                raise ConfigError(
                    f"{variant.name} seed {seed}: no evaluation (is there a "
                    f"{config.data.eval_split!r} split in the dataset, and train.eval_at_end?)"
                )
            names = list(METRIC_TITLES)
            found_rate, mask_iou = _finding(config, evaluation)
            record = RunRecord(
                variant=variant.name,
                seed=seed,
                metrics=_metrics(evaluation.report.mean, names),
                baseline=(
                    _metrics(evaluation.baseline.mean, names)
                    if evaluation.baseline is not None
                    else {}
                ),
                pooled=_metrics(evaluation.report.all, names),
                samples=len(evaluation.records),
                steps=steps,
                train_seconds=train_seconds,
                seconds=time.perf_counter() - started,
                ended_by=ended_by,
                resumed_from=resumed,
                fingerprint=fingerprint,
                found_rate=found_rate,
                mask_iou=mask_iou,
            )
            atomic_write_text(result_path, json.dumps(dataclasses.asdict(record), indent=2) + "\n")
            records[variant.name].append(record)
            print_fn(_progress_line(variant.name, seed, "done", record.seconds))
    sample_config = next(iter(configs.values()), None)
    table = build_table(
        study,
        chosen,
        records,
        skipped,
        seeds=seeds,
        budget_s=None if sample_config is None else sample_config.train.time_budget_s,
        dataset=_dataset_text(sample_config),
        machine=_machine(),
    )
    study_dir.mkdir(parents=True, exist_ok=True)
    markdown = study_dir / "table.md"
    json_path = study_dir / "table.json"
    atomic_write_text(json_path, json.dumps(table, indent=2) + "\n")
    atomic_write_text(markdown, format_table_markdown(table))
    print_fn(format_table_markdown(table))
    print_fn(f"tables: {markdown}, {json_path}")
    return StudyResult(table, markdown, json_path, records, trained)


def _dataset_text(config: RunConfig | None) -> str:
    if config is None:
        return "—"
    data = config.data
    if data.root:
        return f"BOP dataset {data.root} (train: {data.train_split}, eval: {data.eval_split})"
    synth = data.synth
    return (
        f"generated (prgcn synth): {synth.num_scenes} scenes x {synth.frames_per_scene} frames, "
        f"seed {synth.seed}, {synth.options}"
    )


# ---------------------------------------------------------------------------------------------
# the table


def _summary(mean_values: Sequence[float | None]) -> dict[str, Any] | None:
    """``{"values", "mean", "spread"}`` of the seeds' values that exist; None if none does."""
    present = [float(v) for v in mean_values if v is not None]
    if not present:
        return None
    return {"values": present, "mean": statistics.fmean(present), "spread": spread_of(present)}


def _sign(value: float) -> int:
    return (value > 0) - (value < 0)


_DIRECTION = {1: "better", -1: "worse", 0: "no different"}


def build_table(
    study: Study,
    variants: Sequence[Variant],
    records: Mapping[str, Sequence[RunRecord]],
    skipped: Mapping[str, str],
    *,
    seeds: Sequence[int],
    budget_s: float | None,
    dataset: str,
    machine: str,
) -> dict[str, Any]:
    """The study's table as a JSON-ready dict (``table.json``, version 2), from the records.

    Each row: the variant, its model type, state (``"run"`` or ``"not run: ..."``), per metric
    of ours (:attr:`Study.metrics`: the primary metric, then the paper's) the seeds' values,
    mean and spread; the found rate and mask IoU (None where not measured); the paper's value
    per paper metric and its difference to the paper's reference row (``paper_delta``, on the
    first paper metric); against its reference the difference of the primary metric's means
    and the verdict (``"reference"``, ``"better"``, ``"worse"``, ``"tie"``, ``"no verdict (1
    seed)"``, ``"did not learn"``, ``"not ranked"``), what the seeds can resolve
    (``resolution``, :func:`resolution`) and whether the direction agrees with the paper's
    (``paper_direction_agrees``, for a better / worse verdict). The table also carries the
    lines under it: ``resolution_notes``, ``direction_notes`` and a one-sentence ``summary``.
    """
    primary = study.primary_metric
    paper_first = study.paper_metrics[0]
    labels = {v.name: v.label for v in study.variants}
    values = {
        name: {m: [r.metrics[m] for r in runs] for m in study.metrics}
        for name, runs in records.items()
        if runs
    }
    baselines = {
        name: [r.baseline[LEARN_METRIC] for r in runs if LEARN_METRIC in r.baseline]
        for name, runs in records.items()
        if runs
    }
    learn_values = {
        name: [r.metrics[LEARN_METRIC] for r in runs] for name, runs in records.items() if runs
    }
    learnt = {  # None: no baseline in the report (a model file of an older version)
        name: has_learnt(learn_values[name], baselines[name]) if baselines[name] else None
        for name in values
    }
    any_learnt = any(flag is not False for flag in learnt.values())
    rows = []
    for variant in variants:
        source = study.variant(variant.reuse) if variant.reuse else variant
        reference = study.reference_of(variant)
        paper = {m: variant.paper.get(m) for m in study.paper_metrics}
        paper_reference = study.variant(reference).paper.get(paper_first)
        paper_delta = (
            None
            if reference == variant.name or paper[paper_first] is None or paper_reference is None
            else paper[paper_first] - paper_reference
        )
        row: dict[str, Any] = {
            "variant": variant.name,
            "label": variant.label,
            "model_type": source.model.get("type", "prgcn"),
            "reuses": variant.reuse,
            "eval": dict(variant.eval),
            "settings": _settings_of(study, variant),
            "reference": reference,
            "paper": paper,
            "paper_delta": paper_delta,
        }
        if variant.name in skipped or variant.name not in values:
            row.update(state=skipped.get(variant.name, "not run"), seeds=[], metrics={})
            row.update(found_rate=None, mask_iou=None, delta=None, verdict=None, learnt=None)
            row.update(resolution=None, paper_direction_agrees=None)
            rows.append(row)
            continue
        mine = values[variant.name]
        runs = records[variant.name]
        row["state"] = "run"
        row["seeds"] = [r.seed for r in runs]
        row["metrics"] = {
            m: {"values": mine[m], "mean": statistics.fmean(mine[m]), "spread": spread_of(mine[m])}
            for m in study.metrics
        }
        row["found_rate"] = _summary([getattr(r, "found_rate", None) for r in runs])
        row["mask_iou"] = _summary([getattr(r, "mask_iou", None) for r in runs])
        row["learn_metric"] = statistics.fmean(learn_values[variant.name])
        row["baseline"] = (
            statistics.fmean(baselines[variant.name]) if baselines[variant.name] else None
        )
        row["learnt"] = learnt[variant.name]
        delta, verdict, spread = None, None, None
        if not any_learnt:
            verdict = "not ranked"
        elif learnt[variant.name] is False:
            verdict = "did not learn"
        elif reference == variant.name:
            verdict = "reference"
        elif reference not in values or learnt.get(reference) is False:
            verdict = "not ranked (reference did not learn or was not run)"
        else:
            delta, verdict = compare_to_reference(mine[primary], values[reference][primary])
            spread = resolution(mine[primary], values[reference][primary])
        row["delta"], row["verdict"], row["resolution"] = delta, verdict, spread
        row["paper_direction_agrees"] = (
            _sign(delta) == _sign(paper_delta)
            if verdict in ("better", "worse") and delta is not None and paper_delta is not None
            else None
        )
        rows.append(row)
    title = METRIC_TITLES[primary]
    paper_title = METRIC_TITLES[paper_first]
    if not values:
        note = "nothing was run"
    elif not any_learnt:
        note = (
            "no variant learnt beyond the trivial baseline (their "
            f"{METRIC_TITLES[LEARN_METRIC]} < 0.1 d within {LEARN_MARGIN:g} points of it): the "
            "variants are not "
            "ranked; train longer (--budget) or on more data"
        )
    else:
        note = ""
    return {
        "format": "prgcn-study-table",
        "version": 2,
        "study": study.name,
        "title": study.title,
        "paper_table": study.paper_table,
        "paper_dataset": study.paper_dataset,
        "paper_label": study.paper_label,
        "metrics": list(study.metrics),
        "primary_metric": primary,
        "paper_metrics": list(study.paper_metrics),
        "metric_titles": {m: METRIC_TITLES[m] for m in (*study.metrics, *study.paper_metrics)},
        "units": "percent, the mean over the objects of the evaluation split",
        "spread": "sample standard deviation over seeds (ddof 1)",
        "verdict_rule": (
            "better / worse when |difference of means| > 2 se, se = sqrt(s_a²/n_a + s_b²/n_b) "
            "(s: sample std over seeds, n: seeds of the variant a and its reference b); tie "
            "otherwise; no verdict with one seed on either side"
        ),
        "resolution_rule": (
            "resolvable: 2 se with these seeds; seeds needed per row (both rows alike) for a "
            "difference δ: n >= 4 (s_a² + s_b²) / δ², rounded up"
        ),
        "learn_metric": LEARN_METRIC,
        "learn_rule": (
            f"{METRIC_TITLES[LEARN_METRIC]} < 0.1 d beats the trivial baseline's by more than "
            f"max({LEARN_MARGIN:g} points, the variant's spread)"
        ),
        "seeds": list(seeds),
        "budget_s": budget_s,
        "dataset": dataset,
        "machine": machine,
        "learnt": any_learnt,
        "note": note,
        "resolution_notes": _resolution_notes(rows, title, paper_title),
        "direction_notes": _direction_notes(rows, labels, title, paper_title),
        "summary": note if note else _summary_sentence(rows, labels, title),
        "rows": rows,
    }


def _seeds_text(counts: Sequence[int]) -> str:
    a, b = counts
    return f"{a} seeds" if a == b else f"{a} and {b} seeds"


def _resolution_notes(rows: Sequence[Mapping[str, Any]], title: str, paper_title: str) -> list:
    """``"a vs b: resolves ≥ 3.1 points with 3 seeds (...); 1 point needs 29 seeds, ..."``."""
    notes = []
    for row in rows:
        spread = row.get("resolution")
        if spread is None:
            continue
        text = (
            f"{row['variant']} vs {row['reference']}: resolves ≥ {spread['resolvable']:.1f} "
            f"points {title} with {_seeds_text(spread['seeds'])}"
        )
        paper_delta = row.get("paper_delta")
        if paper_delta is not None:
            enough = abs(paper_delta) > spread["resolvable"]
            text += (
                f", {'enough' if enough else 'not enough'} for a difference of the paper's "
                f"size ({paper_delta:+.1f} {paper_title})"
            )
        needed = [
            f"{points} point needs {n} seeds per row"
            if points == "1"
            else f"{points} points need {n}"
            for points, n in spread["seeds_needed"].items()
        ]
        notes.append(text + "; " + ", ".join(needed))
    return notes


def _direction_notes(
    rows: Sequence[Mapping[str, Any]], labels: Mapping[str, str], title: str, paper_title: str
) -> list:
    """One line per row whose better / worse verdict goes against the paper's direction, or one
    line saying that every such row agrees with it."""
    judged = [row for row in rows if row.get("paper_direction_agrees") is not None]
    notes = []
    for row in judged:
        if row["paper_direction_agrees"]:
            continue
        reference = labels.get(row["reference"], row["reference"])
        paper = _DIRECTION[_sign(row["paper_delta"])]
        notes.append(
            f"Direction differs from the paper: {row['label']} is {row['verdict']} than "
            f"{reference} here ({row['delta']:+.1f} {title}), {paper} in the paper "
            f"({row['paper_delta']:+.1f} {paper_title})."
        )
    if judged and not notes:
        notes.append("Every better / worse verdict has the paper's direction.")
    return notes


def _and(items: Sequence[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _summary_sentence(
    rows: Sequence[Mapping[str, Any]], labels: Mapping[str, str], title: str
) -> str:
    """One sentence from the verdicts: who beats or trails its reference by how much, who ties,
    who has no verdict, did not learn or was not run."""
    parts = []
    ties: dict[str, list[str]] = {}  # reference label: the labels that tie with it
    single, untrained, unranked, absent = [], [], [], []
    for row in rows:
        verdict, label = row.get("verdict"), row["label"]
        reference = labels.get(row["reference"], row["reference"])
        if row["state"] != "run":
            absent.append(label)
        elif verdict == "better":
            parts.append(f"{label} beats {reference} by {row['delta']:.1f} points {title}")
        elif verdict == "worse":
            parts.append(f"{label} trails {reference} by {-row['delta']:.1f} points {title}")
        elif verdict == "tie":
            ties.setdefault(reference, []).append(label)
        elif verdict == "no verdict (1 seed)":
            single.append(label)
        elif verdict == "did not learn":
            untrained.append(label)
        elif verdict and verdict.startswith("not ranked"):
            unranked.append(label)
    for reference, labels_tied in ties.items():
        verb = "ties" if len(labels_tied) == 1 else "tie"
        parts.append(f"{_and(labels_tied)} {verb} with {reference}")
    if single:
        parts.append(f"{_and(single)}: no verdict with one seed")
    if untrained:
        parts.append(f"{_and(untrained)} did not learn")
    if unranked:
        parts.append(f"{_and(unranked)} not ranked (reference did not learn or was not run)")
    if absent:
        parts.append(f"{_and(absent)} not run")
    if not parts:
        return "Only reference rows: nothing to compare."
    text = "; ".join(parts)
    return text[0].upper() + text[1:] + "."


def _cell(metric: Mapping[str, Any]) -> str:
    mean, spread = metric["mean"], metric["spread"]
    return f"{mean:.1f}" if spread is None else f"{mean:.1f} ± {spread:.1f}"


def _paper_cell(value: float | None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    return f"{value:.1f}"


def _finding_cell(row: Mapping[str, Any]) -> str:
    found, iou = row.get("found_rate"), row.get("mask_iou")
    if found is None and iou is None:
        return "—"
    return " / ".join("—" if part is None else _cell(part) for part in (found, iou))


def format_table_markdown(table: Mapping[str, Any]) -> str:
    """``table.md``: the paper's table shape, ours (mean ± spread) beside the paper's numbers;
    under it what each comparison's seeds resolve, where the direction differs from the
    paper's, and a one-sentence summary."""
    titles = table["metric_titles"]
    metrics = table["metrics"]
    paper_metrics = table["paper_metrics"]
    primary = table["primary_metric"]
    budget = table["budget_s"]
    finding = any(
        row.get("found_rate") is not None or row.get("mask_iou") is not None
        for row in table["rows"]
    )
    lines = [
        f"# prgcn study {table['study']}: {table['title']} — the paper's {table['paper_table']}",
        "",
        f"- dataset: {table['dataset']}",
        f"- seeds: {', '.join(map(str, table['seeds']))}; training budget per run: "
        + (format_seconds(budget) if budget is not None else "none (train.epochs)"),
        f"- machine: {table['machine']}",
        f"- cells: mean over seeds ± {table['spread']}; {table['units']}",
        f"- verdict on {titles[primary]} against the reference row: {table['verdict_rule']}",
        f"- learnt: {table['learn_rule']}",
    ]
    if finding:
        lines.append(
            "- found / mask IoU: percent of the instances whose object was found / mean IoU "
            "of the segmentation (scene models, segmenter masks)"
        )
    lines += [
        f"- {table['paper_label']}: the paper's numbers on its own metrics, not comparable in "
        "level, only in direction",
        "",
    ]
    head = ["variant", "model.type"]
    head += [f"ours {titles[m]}" for m in metrics]
    head += [f"Δ {titles[primary]} vs reference", "verdict", "ours / baseline ADD(-S)"]
    head += ["found / mask IoU"] if finding else []
    head += [f"paper {titles[m]}" for m in paper_metrics]
    lines.append("| " + " | ".join(head) + " |")
    aligns = ["---", "---", *["--:"] * len(metrics), "--:", "---", "--:"]
    aligns += ["--:"] if finding else []
    aligns += ["--:"] * len(paper_metrics)
    lines.append("|" + "|".join(aligns) + "|")
    for row in table["rows"]:
        model = row["model_type"] + (f" (model of {row['reuses']})" if row["reuses"] else "")
        if row["state"] != "run":
            cells = [row["label"], model, row["state"]]
            cells += [""] * (len(metrics) + 2 + (1 if finding else 0))
        else:
            delta = "" if row["delta"] is None else f"{row['delta']:+.1f}"
            verdict = row["verdict"]
            if row["delta"] is not None:
                verdict += f" (vs {row['reference']})"
            baseline = (
                ""
                if row.get("baseline") is None
                else f"{row['learn_metric']:.1f} / {row['baseline']:.1f}"
            )
            cells = [row["label"], model]
            cells += [_cell(row["metrics"][m]) for m in metrics]
            cells += [delta, verdict, baseline]
            cells += [_finding_cell(row)] if finding else []
        cells += [_paper_cell(row["paper"].get(m)) for m in paper_metrics]
        lines.append("| " + " | ".join(cells) + " |")
    if table["resolution_notes"]:
        lines += ["", f"What the seeds resolve ({table['resolution_rule']}):", ""]
        lines += [f"- {note}" for note in table["resolution_notes"]]
    if table["direction_notes"]:
        lines += [""] + list(table["direction_notes"])
    lines += ["", f"**{table['summary']}.**" if table["note"] else table["summary"]]
    return "\n".join(lines) + "\n"


def describe_studies(study: Study | None = None) -> str:
    """``prgcn study --list``: every study (or one study's variants) with the paper's numbers."""
    if study is None:
        rows = [
            f"{s.name:<15} {s.paper_table}: {s.description} ({len(s.variants)} variants)"
            for s in STUDIES.values()
        ]
        return "\n".join(rows)
    lines = [f"{study.name}: {study.title} ({study.paper_table}); {study.description}", ""]
    titles = [METRIC_TITLES[m] for m in study.paper_metrics]
    lines.append(f"{'variant':<26} {'model.type':<22} " + "  ".join(f"paper {t}" for t in titles))
    for variant in study.variants:
        source = study.variant(variant.reuse) if variant.reuse else variant
        model = source.model.get("type", "prgcn") + (" (reused)" if variant.reuse else "")
        paper = "  ".join(
            f"{_paper_cell(variant.paper.get(m)):>{len(t) + 6}}"
            for m, t in zip(study.paper_metrics, titles, strict=True)
        )
        lines.append(f"{variant.name:<26} {model:<22} {paper}")
    lines += [
        "",
        f"reference: {study.reference}; ranked on ours {METRIC_TITLES[study.primary_metric]}; "
        f"{study.paper_label}",
    ]
    return "\n".join(lines)
