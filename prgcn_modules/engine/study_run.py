"""Running a study: every (variant, seed) as one engine run, its evaluation recorded, the
table written (:func:`run_study`; :mod:`prgcn_modules.engine.study`).
"""

from __future__ import annotations

import dataclasses
import fnmatch
import hashlib
import json
import os
import platform
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..io import atomic_write_text
from .config import EvalConfig, RunConfig, config_to_dict, load_config, save_config
from .runlog import format_seconds
from .study_catalogue import (
    DEFAULT_SEEDS,
    METRIC_TITLES,
    RUN_REF,
    STUDY_BASE_CONFIG,
    Study,
    Variant,
    get_study,
    parse_seeds,
    select_variants,
    settings_of,
)
from .study_table import RunRecord, build_table, format_table_markdown

# ---------------------------------------------------------------------------------------------
# running




_RESULT_FILE = "study-result.json"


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
        needed += [m for value in variant.eval.values() for m in RUN_REF.findall(str(value))]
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
        return RUN_REF.sub(lambda m: str(run_dirs[m.group(1)]), value)
    return value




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
        [*settings_of(study, variant), *overrides],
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
    """``(found rate, mask IoU)`` in percent of one evaluation: for a model that finds the
    objects itself (its task's ``finds_objects``: a scene model) or an object model on a
    segmenter's masks (None, None for ground-truth masks, where nothing is found)."""
    from .config import segmenter_path
    from .models import registered_task

    iou = getattr(evaluation, "mask_iou", None)
    mask_iou = None if iou is None else float(iou) * 100.0
    finds = registered_task(config).finds_objects
    segmented = segmenter_path(getattr(config.eval, "masks", "gt")) is not None
    instances = len(evaluation.records)
    if not (finds or segmented) or instances == 0:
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
