"""The catalogue of studies, as data: :class:`Variant`, :class:`Study`, :data:`STUDIES` (the
paper's tables), and picking studies, seeds and variants (:mod:`prgcn_modules.engine.study`).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..errors import ConfigError
from .demo import DEMO_CONFIG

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
RUN_REF = re.compile(r"\{run:([A-Za-z0-9_.+-]+)\}")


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
            needed += [m for value in variant.eval.values() for m in RUN_REF.findall(str(value))]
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
# With MMF-GCN, its nodes also get each point's colour (PR-GCN's point_colour), and the
# coordinate head reads MMF-GCN's 256 channels unprojected (the study's head): at 320 steps,
# seed 0, DenseFusion w/ MMF-GCN went from 14.0 to 34.8 % ADD(-S) < 0.1 d, w/ both from 18.7
# to 22.7 (docs/studies.md).
_DENSEFUSION_MMFGCN = {**_DENSEFUSION, "point_colour": True}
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
                    {"type": "densefusion+mmfgcn", **_DENSEFUSION_MMFGCN},
                    {"adds_auc": 93.5, "adds_below": 97.2},
                ),
                Variant(
                    "densefusion+both",
                    "DenseFusion w/ PRN + MMF-GCN",
                    {"type": "densefusion+both", **_DENSEFUSION_MMFGCN},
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
                wanted.update(RUN_REF.findall(str(value)))
    return tuple(v for v in study.variants if v.name in wanted)


def _names(study: Study) -> str:
    return ", ".join(v.name for v in study.variants)


def settings_of(study: Study, variant: Variant) -> list[str]:
    """The variant's own settings, after those of the variant whose model it reuses."""
    reused = study.variant(variant.reuse).settings if variant.reuse else ()
    return [*reused, *variant.settings]
