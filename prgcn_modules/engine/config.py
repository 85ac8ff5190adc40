"""Run configuration: frozen dataclasses mirrored by YAML/JSON files, with ``a.b=c`` overrides.

A run is described by one :class:`RunConfig`. It is read from a file (YAML or JSON, the same
nesting as the dataclasses), then command-line overrides ``--set train.epochs=3`` are applied,
and the result is validated field by field: an unknown key raises :class:`ConfigError` naming
the full dotted key and the closest known ones; a value of the wrong type raises
:class:`ConfigError` naming the key, the expected type and what arrived.

Every run writes its *resolved* configuration (the file plus the overrides, every default filled
in) to its output folder, so ``prgcn train --config OUT/config.yaml`` repeats it.

Example::

    cfg = load_config("configs/lmo.yaml", overrides=["train.epochs=2", "data.num_workers=0"])
    cfg.train.optim.lr            # 0.0001
    save_config(cfg, "runs/x/config.yaml")

The ``model`` section is a free mapping: ``type`` names the model in the models registry
(:mod:`prgcn_modules.plugins`; ``"prgcn"`` when left out, and the resolved config always holds
it), the other keys are keyword arguments for that model (for ``prgcn``, the fields of
:class:`prgcn_modules.nn.prgcn.PRGCNConfig`); they are validated when the model is built
(:func:`prgcn_modules.engine.models.build_model`), with the same error messages.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import os
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from ..errors import ConfigError
from ..io import atomic_write_text
from .config_files import merge_into, read_config_file, shipped_recipes_dir

__all__ = [
    "DEFAULT_MODEL_TYPE",
    "cpu_has_native_bf16",
    "resolve_auto_bf16",
    "read_shipped_recipe",
    "SynthConfig",
    "DataConfig",
    "OptimConfig",
    "ScheduleConfig",
    "TrainConfig",
    "EvalConfig",
    "RunConfig",
    "config_from_dict",
    "config_to_dict",
    "validate_section",
    "check_value_ranges",
    "SEGMENTER_PREFIX",
    "DETECTIONS_PREFIX",
    "detections_path",
    "segmenter_path",
    "VALUE_RANGES",
    "parse_override",
    "apply_overrides",
    "load_config",
    "save_config",
    "read_config_file",
]

T = TypeVar("T")

#: ``model.type`` when a config leaves it out: the models-registry name of PR-GCN.
DEFAULT_MODEL_TYPE = "prgcn"


@dataclass(frozen=True)
class SynthConfig:
    """The generated dataset used when ``data.root`` is not given (``prgcn demo``, quick runs).

    Passed to :func:`prgcn_modules.data.synth.generate_dataset`; the dataset is cached under
    ``cache_dir`` (default: ``$XDG_CACHE_HOME/prgcn_modules`` or ``~/.cache/prgcn_modules``) in
    a folder named after these settings, so a second run reuses it.
    """

    num_scenes: int = 6  # scenes in the whole dataset (train and test splits)
    frames_per_scene: int = 8  # frames rendered per scene
    seed: int = 0  # the generator's seed; the dataset is a pure function of these settings
    cache_dir: str | None = None  # None: the user's cache folder
    options: dict[str, Any] = field(default_factory=dict)  # extra generate_dataset keywords


@dataclass(frozen=True)
class DataConfig:
    """Where the object samples come from and how they are made."""

    root: str | None = None  # a BOP dataset folder; None generates a synthetic one (synth)
    preset: str | None = None  # "lm", "lmo", "ycbv", "builtin" or None (models_info symmetries)
    train_split: str = "train"  # BOP split used for training
    eval_split: str = "test"  # BOP split used by eval and the end-of-run evaluation
    scene_ids: tuple[int, ...] | None = None  # None: every scene of the split
    num_points: int = 100  # N raw points per object sample (the paper's 100)
    num_model_points: int = 500  # P model points for the pose loss and metrics (DenseFusion)
    num_gt_points: int = 512  # G points of the complete GT cloud (PRN's Chamfer target)
    n_scene: int = 2048  # points per scene sample (scene models, PVN3D-style); PVN3D: 12,288
    augment: bool = True  # DenseFusion-style training augmentation (never during eval)
    num_workers: int = 0  # DataLoader worker processes
    max_bad_fraction: float = 0.5  # abort when more than this fraction of samples is unusable
    synth: SynthConfig = field(default_factory=SynthConfig)
    sample_options: dict[str, Any] = field(default_factory=dict)  # extra ObjectSampleDataset kw


@dataclass(frozen=True)
class OptimConfig:
    """Adam as the paper: lr 1e-4, multiplied by ``lr_decay`` once at ``lr_decay_at`` x epochs.

    ``schedule="cosine"`` instead decays the rate along a half cosine to 0 over the run, and
    ``warmup_steps`` ramps it up linearly over the first steps (both: what a short, budgeted run
    needs, see :func:`prgcn_modules.engine.train.learning_rate_factor`). With a time budget the
    run's progress is the larger of its share of the steps and its share of the budget.
    """

    lr: float = 1e-4  # generator (PRN, MMF-GCN, heads, texture encoder) learning rate
    discriminator_lr: float = 1e-4  # PointDiscriminator learning rate
    betas: tuple[float, float] = (0.9, 0.999)  # Adam's defaults
    weight_decay: float = 0.0  # the paper uses none
    lr_decay: float = 0.3  # the paper's decay factor
    lr_decay_at: float = 0.5  # fraction of train.epochs at which the decay happens ("half")
    grad_clip_norm: float | None = None  # clip the generator's gradient norm; None: no clipping
    schedule: str = "step"  # "step": the paper's one decay; "cosine": half cosine to 0
    warmup_steps: int = 0  # linear warm-up of the rate over this many steps (0: none)


@dataclass(frozen=True)
class ScheduleConfig:
    """The paper's progressive schedule, in epochs: PRN first, then alternate, then jointly.

    Epochs ``[0, prn_epochs)`` train PRN alone on L_prn (batch ``train.prn_batch_size``);
    ``[prn_epochs, prn_epochs + alternate_epochs)`` alternate, every ``alternate_every`` steps,
    between a PRN step (L_prn, PRN parameters) and a pose step (L_pose, every other generator
    parameter); the remaining epochs train everything on L = L_pose + mu L_prn. A model without
    PRN (``use_prn=False``) trains jointly from the first epoch.
    """

    prn_epochs: int = 0
    alternate_epochs: int = 0
    alternate_every: int = 1
    discriminator_steps: int = 1  # discriminator updates after each generator step using PRN


@dataclass(frozen=True)
class TrainConfig:
    """Training loop settings (``prgcn train``)."""

    epochs: int = 50
    batch_size: int = 8  # object samples per step in the pose phases
    prn_batch_size: int = 48  # the paper's PRN batch, used in the PRN-only phase
    max_steps_per_epoch: int | None = None  # cut epochs short (smoke runs); None: full epochs
    time_budget_s: float | None = None  # stop after the step that crosses it, checkpoint, eval
    seed: int = 0  # weights, data order (a pure function of seed and epoch), augmentation
    bf16: bool = False  # bfloat16 autocast for forward passes (CPU and CUDA); a file's "auto":
    # on where the CPU computes bf16 natively (cpu_has_native_bf16), resolved when it is read
    device: str = "auto"  # "auto" (cuda:LOCAL_RANK when available, else cpu), "cpu", "cuda:0"
    num_threads: int | None = None  # torch intra-op threads; None leaves torch's choice
    checkpoint_every_steps: int = 0  # also checkpoint inside an epoch; 0: only at epoch ends
    keep_last: int = 3  # checkpoints kept in OUT/checkpoints
    log_every_steps: int = 10  # JSONL log line every this many steps (and at epoch ends)
    tensorboard: bool = False  # loss parts, lr, val metrics also as TensorBoard events in OUT/
    progress: bool = True  # a tqdm progress bar on rank 0
    deterministic: bool = False  # bitwise reproducible, across processes too (slower; train.py)
    frozen_norm: bool = False  # BatchNorm layers in eval mode (frozen statistics); see train.py
    eval_at_end: bool = True  # evaluate on data.eval_split after the last epoch
    val_samples: int = 0  # eval-split samples (scene models: frames) scored per epoch; 0: off
    optim: OptimConfig = field(default_factory=OptimConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation settings (``prgcn eval`` and the end-of-training evaluation)."""

    batch_size: int = 16
    max_samples: int | None = None  # evaluate only the first this many object samples
    threshold_fraction: float = 0.1  # ADD(-S) accuracy at this fraction of the diameter
    auc_max_threshold: float = 0.1  # ADD-S AUC upper limit in metres (YCB-Video: 0.1 m)
    adds_threshold: float = 0.02  # the "ADD-S < 2 cm" column, metres
    plots: bool = True  # accuracy-vs-threshold PNG per object; false: no picture at all
    contact_sheet: bool = True  # contact_sheet.png: 6 frames with GT and estimated outlines
    bop_csv: bool = True  # BOP19 results CSV
    masks: str = "gt"  # object crops from "gt" masks or "segmenter:PATH" (a pvn3d run's masks)
    bop19: bool = True  # also score AR_VSD, AR_MSSD, AR_MSPD and AR (docs/metrics.md)
    vsd_delta: float = 0.015  # VSD visibility tolerance, metres (BOP19: 15 mm)
    max_bad_fraction: float = 0.05  # stop when more instances than this have unusable data
    add_points: str = "sampled"  # ADD/ADD-S on "sampled" model points or the "models_eval" vertices


@dataclass(frozen=True)
class RunConfig:
    """Everything one ``prgcn train`` / ``eval`` run needs; written to OUT/config.yaml."""

    output_dir: str = "out/prgcn"
    model: dict[str, Any] = field(default_factory=dict)  # type (default "prgcn") + its kwargs
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def __post_init__(self) -> None:
        # The resolved config (config.yaml, every checkpoint) names its model type.
        if isinstance(self.model, Mapping) and "type" not in self.model:
            object.__setattr__(self, "model", {"type": DEFAULT_MODEL_TYPE, **self.model})


# --------------------------------------------------------------------------------------------
# dict <-> dataclass


_NATIVE_BF16_FLAGS = ("avx512_bf16", "amx_bf16")


def cpu_has_native_bf16(cpuinfo: str | os.PathLike[str] = "/proc/cpuinfo") -> bool:
    """True when this CPU computes bfloat16 natively (AVX512-BF16 or AMX-BF16 in the kernel's
    ``cpuinfo`` flags), where ``train.bf16`` autocast speeds a step up (1.7x measured with
    AMX); without them (e.g. an AVX2-only CPU) PyTorch emulates bf16 and autocast runs up to
    10x slower. False when the flags cannot be read (another OS)."""
    try:
        text = Path(cpuinfo).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return False
    for line in text.splitlines():
        if line.startswith("flags"):
            flags = set(line.partition(":")[2].split())
            return any(flag in flags for flag in _NATIVE_BF16_FLAGS)
    return False


def _type_name(hint: Any) -> str:
    if isinstance(hint, type):
        return hint.__name__
    return str(hint).replace("typing.", "")


def _unknown_key_message(key: str, prefix: str, known: Iterable[str]) -> str:
    known = sorted(known)
    close = difflib.get_close_matches(key, known, n=3, cutoff=0.5)
    hint = f"; did you mean {' or '.join(repr(prefix + c) for c in close)}?" if close else ""
    return (
        f"unknown config key {prefix + key!r}{hint} (known keys under "
        f"{prefix.rstrip('.') or 'the top level'}: {', '.join(known)})"
    )


def _coerce(value: Any, hint: Any, key: str) -> Any:
    """Return ``value`` converted to the annotated type ``hint`` or raise ConfigError."""
    origin = typing.get_origin(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None:
            if type(None) in options:
                return None
            raise ConfigError(f"config key {key!r} must be {_type_name(hint)}; got null")
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _coerce(value, option, key)
            except ConfigError as error:
                errors.append(error)
        raise ConfigError(
            f"config key {key!r} must be {_type_name(hint)}; got {value!r} ({type(value).__name__})"
        )
    if dataclasses.is_dataclass(hint):
        if isinstance(value, hint):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(
                f"config key {key!r} must be a mapping of {hint.__name__} fields; "
                f"got {value!r} ({type(value).__name__})"
            )
        return config_from_dict(hint, value, prefix=f"{key}.")
    if origin in (tuple, list):
        if isinstance(value, str) or not isinstance(value, Iterable):
            raise ConfigError(
                f"config key {key!r} must be a list ({_type_name(hint)}); got {value!r}"
            )
        items = list(value)
        args = typing.get_args(hint)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(items) != len(args):
                raise ConfigError(
                    f"config key {key!r} must have {len(args)} items ({_type_name(hint)}); "
                    f"got {len(items)}: {value!r}"
                )
            converted = [
                _coerce(v, a, f"{key}[{i}]")
                for i, (v, a) in enumerate(zip(items, args, strict=True))
            ]
        else:
            item_hint = args[0] if args else Any
            converted = [_coerce(v, item_hint, f"{key}[{i}]") for i, v in enumerate(items)]
        return tuple(converted) if origin is tuple else converted
    if origin is dict or hint is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"config key {key!r} must be a mapping; got {value!r}")
        return {str(k): v for k, v in value.items()}
    if hint is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "yes", "no", "on", "off"):
            return value.lower() in ("true", "yes", "on")
        raise ConfigError(f"config key {key!r} must be true or false; got {value!r}")
    if hint is int:
        if isinstance(value, bool):
            raise ConfigError(f"config key {key!r} must be an integer; got {value!r}")
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            try:
                return int(value)
            except ValueError:
                pass
        raise ConfigError(f"config key {key!r} must be an integer; got {value!r}")
    if hint is float:
        if isinstance(value, bool):
            raise ConfigError(f"config key {key!r} must be a number; got {value!r}")
        if isinstance(value, int | float):
            return float(value)
        if isinstance(value, str):
            try:  # YAML reads "1e-4" (no dot) as a string
                return float(value)
            except ValueError:
                pass
        raise ConfigError(f"config key {key!r} must be a number; got {value!r}")
    if hint is str:
        if isinstance(value, str):
            return value
        if isinstance(value, int | float) and not isinstance(value, bool):
            return str(value)
        raise ConfigError(f"config key {key!r} must be a string; got {value!r}")
    if typing.get_origin(hint) is typing.Literal:
        if value in typing.get_args(hint):
            return value
        raise ConfigError(
            f"config key {key!r} must be one of {list(typing.get_args(hint))}; got {value!r}"
        )
    if isinstance(hint, type) and isinstance(value, hint):
        return value
    raise ConfigError(f"config key {key!r}: unsupported value {value!r} for {_type_name(hint)}")


def config_from_dict(cls: type[T], data: Mapping[str, Any] | None, *, prefix: str = "") -> T:
    """Build the dataclass ``cls`` from a (nested) mapping, validating keys and types.

    Args:
        cls: a dataclass type (e.g. :class:`RunConfig`, or a module's own config class).
        data: the mapping read from a file; missing keys take the dataclass defaults.
        prefix: dotted path of this section, used in error messages (``"train."``).

    Raises:
        ConfigError: an unknown key (named in full, with close matches), or a value that
            cannot be converted to the field's annotated type.
    """
    if not dataclasses.is_dataclass(cls):
        raise ConfigError(f"{cls!r} is not a config dataclass")
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ConfigError(
            f"config section {prefix.rstrip('.') or '<top level>'} must be a mapping; "
            f"got {type(data).__name__}"
        )
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            raise ConfigError(_unknown_key_message(str(key), prefix, fields))
    kwargs = {name: _coerce(value, hints[name], prefix + name) for name, value in data.items()}
    try:
        config = cls(**kwargs)
    except (TypeError, ValueError) as error:
        if isinstance(error, ConfigError):
            raise
        section = prefix.rstrip(".") or cls.__name__
        raise ConfigError(f"invalid config section {section}: {error}") from error
    if cls is RunConfig:
        check_value_ranges(config)
    return config


def config_to_dict(config: Any) -> Any:
    """The plain (JSON/YAML-ready) nested dict of a config dataclass; tuples become lists."""
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return {f.name: config_to_dict(getattr(config, f.name)) for f in dataclasses.fields(config)}
    if isinstance(config, Mapping):
        return {str(k): config_to_dict(v) for k, v in config.items()}
    if isinstance(config, tuple | list):
        return [config_to_dict(v) for v in config]
    if isinstance(config, Path):
        return str(config)
    return config


def validate_section(cls: type[T], data: Mapping[str, Any] | T | None, section: str) -> T:
    """Build a foreign config dataclass (e.g. ``PRGCNConfig``) from the ``section`` mapping."""
    if isinstance(data, cls):
        return data
    return config_from_dict(cls, data, prefix=f"{section}.")


# --------------------------------------------------------------------------------------------
# files and overrides


def _parse_scalar(text: str) -> Any:
    """A YAML scalar or flow value (``3``, ``1e-4``, ``null``, ``[1, 2]``, ``{a: 1}``)."""
    try:
        import yaml
    except ImportError:  # pragma: no cover - PyYAML is installed with the library's extras
        try:
            return json.loads(text)
        except json.JSONDecodeError:
            return text
    try:
        return yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError:
        return text


def parse_override(text: str) -> tuple[tuple[str, ...], Any]:
    """Split ``"train.optim.lr=3e-4"`` into ``(("train", "optim", "lr"), 0.0003)``.

    The value is read as YAML (numbers, ``true``/``false``, ``null``, ``[1, 2]``); it is
    converted to the field's type when the config is built.
    """
    if not isinstance(text, str) or "=" not in text:
        raise ConfigError(f"an override must look like key.sub=value; got {text!r}")
    key, _, raw = text.partition("=")
    key = key.strip()
    parts = tuple(key.split("."))
    if not key or any(not p for p in parts):
        raise ConfigError(f"an override must look like key.sub=value; got {text!r}")
    return parts, _parse_scalar(raw)


def apply_overrides(data: Mapping[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Return a deep copy of the nested mapping ``data`` with each ``a.b=c`` override applied.

    Keys are checked against :class:`RunConfig` when the result is built, not here, so an
    override may set a key the file did not mention (any known field).
    """
    result = json.loads(json.dumps(config_to_dict(dict(data))))
    for text in overrides:
        parts, value = parse_override(text)
        node = result
        for depth, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            elif not isinstance(child, dict):
                raise ConfigError(
                    f"override {text!r}: {'.'.join(parts[: depth + 1])!r} is a value, not a section"
                )
            node = child
        node[parts[-1]] = value
    return result


def load_config(
    path: str | os.PathLike[str] | None = None,
    *,
    overrides: Iterable[str] = (),
    base: Mapping[str, Any] | None = None,
    cls: type[T] = RunConfig,  # type: ignore[assignment]
) -> T:
    """Read a run configuration: ``base`` (defaults), then the file, then the overrides.

    Args:
        path: a YAML or JSON file, or None for the defaults alone.
        overrides: ``"a.b=c"`` strings (the ``--set`` options), applied in order.
        base: a mapping applied before the file (e.g. the demo's small defaults).
        cls: the dataclass to build (default :class:`RunConfig`).
    """
    data: dict[str, Any] = json.loads(json.dumps(config_to_dict(dict(base or {}))))
    if path is not None:
        merge_into(data, read_config_file(path))
    data = apply_overrides(data, overrides)
    return config_from_dict(cls, resolve_auto_bf16(data))


def read_shipped_recipe(name: str) -> dict[str, Any]:
    """The shipped recipe ``name`` (a file of ``configs/``, e.g. ``"demo.yaml"``) as a mapping,
    its ``base`` files merged and ``train.bf16: auto`` resolved for this machine."""
    return resolve_auto_bf16(read_config_file(shipped_recipes_dir() / name))


AUTO = "auto"


def resolve_auto_bf16(data: dict[str, Any]) -> dict[str, Any]:
    """``train.bf16: auto`` → :func:`cpu_has_native_bf16` (in place; ``data`` is returned).

    The demo's recipe says ``auto``: bfloat16 autocast where the CPU computes it natively (1.7x
    the fp32 steps with AMX), fp32 where it would be emulated (10x slower on AVX2). The resolved
    config, as every run writes it, holds the boolean that was used. On a GPU, say true or false.
    """
    train = data.get("train")
    if isinstance(train, dict) and isinstance(train.get("bf16"), str):
        if train["bf16"].strip().lower() == AUTO:
            train["bf16"] = cpu_has_native_bf16()
    return data


def save_config(config: Any, path: str | os.PathLike[str]) -> Path:
    """Write a config dataclass as YAML (``.yaml``/``.yml``) or JSON, atomically."""
    path = Path(path)
    data = config_to_dict(config)
    if path.suffix.lower() in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:  # pragma: no cover - JSON is valid YAML
            text = json.dumps(data, indent=2) + "\n"
        else:
            text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
    else:
        text = json.dumps(data, indent=2) + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, text)
    return path


# --------------------------------------------------------------------------------------------
# value ranges (kept in this one section: a new option adds one line to VALUE_RANGES)


class _Range:
    """``low < value`` / ``low <= value`` and the same at the top; None bounds are open."""

    def __init__(self, low=None, high=None, *, low_open=False, high_open=False, text=""):
        self.low, self.high, self.low_open, self.high_open = low, high, low_open, high_open
        self.text = text

    def holds(self, value: Any) -> bool:
        if isinstance(value, float) and value != value:  # NaN fits no range
            return False
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        if self.high is not None and (value >= self.high if self.high_open else value > self.high):
            return False
        return value not in (float("inf"), float("-inf"))


_COUNT = _Range(1, text="an integer >= 1")
_NON_NEGATIVE_INT = _Range(0, text="an integer >= 0")
_POSITIVE = _Range(0, low_open=True, text="a finite number > 0")
_NON_NEGATIVE = _Range(0, text="a finite number >= 0")
_FRACTION = _Range(0, 1, text="a number in [0, 1]")

VALUE_RANGES: dict[str, _Range] = {
    "data.num_points": _COUNT,
    "data.num_model_points": _COUNT,
    "data.num_gt_points": _COUNT,
    "data.n_scene": _COUNT,
    "data.num_workers": _NON_NEGATIVE_INT,
    "data.max_bad_fraction": _FRACTION,
    "data.synth.num_scenes": _COUNT,
    "data.synth.frames_per_scene": _COUNT,
    "data.synth.seed": _NON_NEGATIVE_INT,
    "train.epochs": _COUNT,
    "train.batch_size": _COUNT,
    "train.prn_batch_size": _COUNT,
    "train.max_steps_per_epoch": _COUNT,
    "train.time_budget_s": _NON_NEGATIVE,  # 0: stop after the first step (smoke runs)
    "train.seed": _NON_NEGATIVE_INT,
    "train.num_threads": _COUNT,
    "train.checkpoint_every_steps": _NON_NEGATIVE_INT,
    "train.keep_last": _COUNT,
    "train.log_every_steps": _COUNT,
    "train.val_samples": _NON_NEGATIVE_INT,  # 0: no validation
    "train.optim.warmup_steps": _NON_NEGATIVE_INT,  # 0: no warm-up
    "train.optim.lr": _POSITIVE,
    "train.optim.discriminator_lr": _POSITIVE,
    "train.optim.betas[0]": _Range(0, 1, high_open=True, text="a number in [0, 1)"),
    "train.optim.betas[1]": _Range(0, 1, high_open=True, text="a number in [0, 1)"),
    "train.optim.weight_decay": _NON_NEGATIVE,
    "train.optim.lr_decay": _Range(0, 1, low_open=True, text="a number in (0, 1]"),
    "train.optim.lr_decay_at": _FRACTION,
    "train.optim.grad_clip_norm": _POSITIVE,
    "train.schedule.prn_epochs": _NON_NEGATIVE_INT,
    "train.schedule.alternate_epochs": _NON_NEGATIVE_INT,
    "train.schedule.alternate_every": _COUNT,
    "train.schedule.discriminator_steps": _NON_NEGATIVE_INT,
    "eval.batch_size": _COUNT,
    "eval.max_samples": _COUNT,
    "eval.threshold_fraction": _POSITIVE,
    "eval.auc_max_threshold": _POSITIVE,
    "eval.adds_threshold": _POSITIVE,
    "eval.vsd_delta": _POSITIVE,
    "eval.max_bad_fraction": _FRACTION,
}
"""The allowed range of each numeric setting, by dotted key (``None`` is always allowed
where the field is optional: it means "off" or "the default")."""


def _lookup(config: Any, key: str) -> Any:
    value = config
    for part in key.split("."):
        name, _, index = part.partition("[")
        value = getattr(value, name, None) if not isinstance(value, Mapping) else value.get(name)
        if value is not None and index:
            value = value[int(index.rstrip("]"))]
    return value


SEGMENTER_PREFIX = "segmenter:"
DETECTIONS_PREFIX = "detections:"


def detections_path(masks: Any) -> Path | None:
    """The file of an ``eval.masks`` value ``"detections:FILE"`` (BOP default detections,
    :mod:`prgcn_modules.data.detections`); None for any other value."""
    if isinstance(masks, str) and masks.startswith(DETECTIONS_PREFIX):
        path = masks[len(DETECTIONS_PREFIX) :].strip()
        if path:
            return Path(path).expanduser()
    return None


def segmenter_path(masks: Any) -> Path | None:
    """The segmenter of an ``eval.masks`` value: None for ``"gt"`` (ground-truth masks) and
    ``"detections:FILE"`` (:func:`detections_path`), the path of ``"segmenter:PATH"`` (a
    trained ``pvn3d`` run folder or its ``model.pt``).

    Raises:
        ConfigError: anything else (the file itself is checked when the evaluation loads it).
    """
    if masks == "gt" or detections_path(masks) is not None:
        return None
    if isinstance(masks, str) and masks.startswith(SEGMENTER_PREFIX):
        path = masks[len(SEGMENTER_PREFIX) :].strip()
        if path:
            return Path(path).expanduser()
    raise ConfigError(
        "config key 'eval.masks' must be 'gt' (ground-truth masks), 'segmenter:PATH' (PATH a "
        "trained pvn3d run folder or its model.pt, whose semantic head gives the masks) or "
        f"'detections:FILE' (a BOP default-detections JSON); got {masks!r}"
    )


def check_value_ranges(config: RunConfig) -> RunConfig:
    """Refuse settings outside their range (:data:`VALUE_RANGES`) before any work starts:
    a negative learning rate, a batch size of 0, NaN, and for PR-GCN (``model.type``
    absent or ``"prgcn"``) ``model.k`` larger than ``data.num_points`` (the kNN graph of N
    points has at most N neighbours per point).

    Returns:
        ``config`` unchanged.

    Raises:
        ConfigError: names the dotted key, the allowed range and the value.
    """
    for key, allowed in VALUE_RANGES.items():
        value = _lookup(config, key)
        if value is not None and not allowed.holds(value):
            raise ConfigError(f"config key {key!r} must be {allowed.text}; got {value!r}")
    segmenter_path(config.eval.masks)
    if config.eval.add_points not in ("sampled", "models_eval"):
        raise ConfigError(
            "config key 'eval.add_points' must be 'sampled' (the data's model points) or "
            f"'models_eval' (the BOP evaluation meshes' vertices); got {config.eval.add_points!r}"
        )
    model = config.model
    if model.get("type", "prgcn") != "prgcn":  # another registered model checks its own
        return config
    for key in ("k", "num_refined_samples", "num_refined"):
        value = model.get(key)
        if value is not None and (
            isinstance(value, bool) or not isinstance(value, int) or value < 1
        ):
            raise ConfigError(f"config key 'model.{key}' must be an integer >= 1; got {value!r}")
    k = model.get("k")
    if k is None:
        from ..nn.prgcn import PRGCNConfig  # the model's own default (torch: imported only here)

        k = {f.name: f.default for f in dataclasses.fields(PRGCNConfig)}["k"]
    if k > config.data.num_points:
        raise ConfigError(
            f"config key 'model.k' ({k}) must be <= data.num_points ({config.data.num_points}): "
            "each point's kNN graph holds at most the N raw points; lower model.k or raise "
            "data.num_points"
        )
    return config
