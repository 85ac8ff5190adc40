"""A study's table in the shape of the paper's: ours on the ranking metric and each paper
metric, the paper's numbers beside them, the notes (:func:`build_table`;
:mod:`prgcn_modules.engine.study`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .runlog import format_seconds
from .study_catalogue import (
    LEARN_MARGIN,
    LEARN_METRIC,
    METRIC_TITLES,
    STUDIES,
    Study,
    Variant,
    settings_of,
)
from .study_numbers import compare_to_reference, has_learnt, resolution, spread_of

# ---------------------------------------------------------------------------------------------
# the table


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
            "settings": settings_of(study, variant),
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
