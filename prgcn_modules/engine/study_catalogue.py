"""The catalogue of studies: :class:`Variant`, :class:`Study`, :data:`STUDIES` (the paper's
tables, read from the shipped study files ``configs/studies/*.yaml``), :func:`load_study` for a
study file of one's own, and picking studies, seeds and variants
(:mod:`prgcn_modules.engine.study`).
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from .config import read_shipped_recipe
from .config_files import read_config_file, resolve_bases, shipped_recipes_dir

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
# the studies, read from the shipped recipes (configs/studies/*.yaml, configs/study-runs.yaml)

STUDY_KEYS = (
    "name",
    "title",
    "paper_table",
    "paper_dataset",
    "paper_metrics",
    "reference",
    "description",
    "primary_metric",
    "variants",
    "anchors",
)
"""The keys of a study file; ``anchors`` holds YAML anchors the variants refer to (ignored)."""
VARIANT_KEYS = ("name", "label", "model", "paper", "reference", "eval", "reuse", "settings")
"""The keys of one entry of a study file's ``variants``."""


def _check_keys(data: Mapping[str, Any], known: Sequence[str], where: str) -> None:
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; known: {', '.join(known)}")


def _variant_from(data: Any, path: Path, index: int) -> Variant:
    where = f"study file {path}, variants[{index}]"
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: must be a mapping; got {type(data).__name__}")
    if isinstance(data.get("name"), str):
        where += f" ({data['name']!r})"
    _check_keys(data, VARIANT_KEYS, where)
    for key in ("name", "label"):
        if not isinstance(data.get(key), str):
            raise ConfigError(f"{where}: {key!r} must be a string; got {data.get(key)!r}")
    for key in ("model", "paper", "eval"):
        if not isinstance(data.get(key, {}), Mapping):
            raise ConfigError(f"{where}: {key!r} must be a mapping; got {data[key]!r}")
    settings = data.get("settings", [])
    if not isinstance(settings, list) or not all(isinstance(x, str) for x in settings):
        raise ConfigError(f"{where}: 'settings' must be a list of KEY=VALUE strings")
    model = resolve_bases(data.get("model", {}), here=path.parent, where=("model",), named_by=where)
    return Variant(
        name=data["name"],
        label=data["label"],
        model=model,
        paper={str(k): (None if v is None else float(v)) for k, v in data.get("paper", {}).items()},
        reference=data.get("reference"),
        eval=dict(data.get("eval", {})),
        reuse=data.get("reuse"),
        settings=tuple(settings),
    )


def load_study(path: str | os.PathLike[str]) -> Study:
    """The :class:`Study` of a study file (``configs/studies/*.yaml``, or a user's own, which
    ``prgcn study FILE.yaml`` runs). A variant's ``model`` may start from another file's
    ``model`` section (``base: ../demo.yaml``, see :mod:`~prgcn_modules.engine.config_files`).

    Raises:
        ConfigError: a missing file, an unknown or missing key, or what :class:`Study` refuses.
    """
    path = Path(path)
    data = read_config_file(path)
    where = f"study file {path}"
    _check_keys(data, STUDY_KEYS, where)
    missing = [
        k
        for k in ("name", "title", "paper_table", "paper_metrics", "reference", "variants")
        if k not in data
    ]
    if missing:
        raise ConfigError(f"{where}: missing key(s) {missing}")
    variants = data["variants"]
    if not isinstance(variants, list) or not variants:
        raise ConfigError(f"{where}: 'variants' must be a non-empty list")
    options = {k: data[k] for k in ("description", "paper_dataset", "primary_metric") if k in data}
    return Study(
        name=str(data["name"]),
        title=str(data["title"]),
        paper_table=str(data["paper_table"]),
        paper_metrics=tuple(data["paper_metrics"]),
        variants=tuple(_variant_from(v, path, i) for i, v in enumerate(variants)),
        reference=str(data["reference"]),
        **{k: str(v) for k, v in options.items()},
    )


def _paper_order(study: Study) -> tuple[int, str]:
    number = re.search(r"\d+", study.paper_table)
    return (int(number.group()) if number else 1_000_000, study.name)


STUDY_RECIPES = "studies"
"""The folder of the shipped study files (``configs/studies``)."""
STUDY_RUNS_RECIPE = "study-runs.yaml"
"""The run recipe every study run starts from (``configs/study-runs.yaml``)."""

STUDY_BASE_CONFIG: dict[str, Any] = {
    key: value
    for key, value in read_shipped_recipe(STUDY_RUNS_RECIPE).items()
    if key in ("data", "train", "eval")  # each variant sets its own model and output folder
}
"""The base of every study run (``configs/study-runs.yaml``): the demo's dataset and training
recipe, a per-run budget (:data:`DEFAULT_BUDGET_S`), a capped evaluation (320 samples, no plots,
no BOP CSV) and no validation curves."""
DEFAULT_BUDGET_S = float(STUDY_BASE_CONFIG["train"]["time_budget_s"])
"""Training seconds per (variant, seed) by default (``configs/study-runs.yaml``): the six
generalization variants x three seeds x (240 s + evaluation) fit in about 80 minutes on 2 CPU
cores."""

STUDIES: dict[str, Study] = {
    study.name: study
    for study in sorted(
        (load_study(path) for path in (shipped_recipes_dir() / STUDY_RECIPES).glob("*.yaml")),
        key=_paper_order,
    )
}
"""Every study of ``prgcn study``, by name, in the order of the paper's tables (the files of
``configs/studies``)."""


def get_study(name: str) -> Study:
    """The study called ``name``, or the study file ``name`` (``.yaml``/``.yml``/``.json``);
    ConfigError listing the known ones otherwise."""
    if isinstance(name, Study):
        return name
    if str(name).lower().endswith((".yaml", ".yml", ".json")):
        return load_study(name)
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
