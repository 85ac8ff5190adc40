"""From a run config's ``model`` section to a model that keeps the engine's contract.

- :func:`model_type` / :func:`model_config` — the ``model`` section read;
- :func:`build_model` / :func:`load_trained_model` — the model ``model.type`` names in the
  models registry (:mod:`prgcn_modules.plugins`; default ``"prgcn"``), built from the rest of
  the ``model`` section (for ``prgcn`` and ``dgcnn-baseline`` its keys are
  :class:`prgcn_modules.nn.prgcn.PRGCNConfig` fields, validated with the same messages as the
  rest of the config) and checked against the engine's model contract
  (:func:`check_trainable_model`);
- :func:`forward_batch` — a collated batch through a model (as its task calls it);
- :func:`registered_batch_kind` / :func:`registered_task` — the task of ``model.type``, known
  before the model is built.

The factories the built-in names point to are in :mod:`prgcn_modules.builtin`.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch

from ..errors import CheckpointError, ConfigError, InputError, PluginError, UnknownModuleError
from .checkpoint import load_checkpoint, load_module_state
from .config import (
    DEFAULT_MODEL_TYPE,
    RunConfig,
    config_from_dict,
    validate_section,
)
from .task import DEFAULT_TASK, Task, check_task_name, get_task, model_task, task_names

__all__ = [
    "model_config",
    "model_type",
    "registered_batch_kind",
    "registered_task",
    "check_trainable_model",
    "INPUT_KEYS",
    "forward_batch",
    "build_model",
    "load_trained_model",
]


def model_type(model: Mapping[str, Any]) -> str:
    """``model.type`` of a ``model`` section: the models-registry name (default ``"prgcn"``)."""
    name = model.get("type", DEFAULT_MODEL_TYPE)
    if not isinstance(name, str) or not name:
        raise ConfigError(
            f"config key 'model.type' must be a model name such as 'prgcn'; got {name!r}"
        )
    return name


def _with_data_sizes(
    model: Mapping[str, Any], *, num_objects: int, num_points: int
) -> tuple[dict[str, Any], set[str]]:
    """The ``model`` section less ``type``, plus the data's sizes; also the keys the data gave."""
    section = {key: value for key, value in model.items() if key != "type"}
    given = set()
    for key, value in (("num_objects", num_objects), ("num_points", num_points)):
        if key in section:
            if int(section[key]) != value:
                raise ConfigError(
                    f"model.{key} is {section[key]} but the data gives {value}; leave it out"
                )
        else:
            given.add(key)
        section[key] = value
    return section, given


def model_config(model: Mapping[str, Any], *, num_objects: int, num_points: int):
    """The :class:`PRGCNConfig` of a run: the ``model`` section plus the dataset's sizes.

    ``num_objects`` comes from the dataset and ``num_points`` from ``data.num_points`` unless
    the section sets them; a section that contradicts the data is a ConfigError. ``type`` is
    not a PRGCNConfig field and is left out.
    """
    from ..nn.prgcn import PRGCNConfig

    section, _ = _with_data_sizes(model, num_objects=num_objects, num_points=num_points)
    return validate_section(PRGCNConfig, section, "model")


def registered_batch_kind(config: RunConfig) -> str:
    """The batch kind of ``config.model.type``'s registry factory (its ``batch_kind``
    attribute, default ``"object"``: a registered task's name), known before the model is
    built."""
    from ..plugins import get_registry

    entry = get_registry("models").entry(model_type(config.model))
    kind = getattr(entry.obj, "batch_kind", DEFAULT_TASK)
    return check_task_name(kind, f"{entry.name}.batch_kind")


def registered_task(config: RunConfig) -> Task:
    """The task (:class:`~prgcn_modules.engine.task.Task`) of ``config.model.type``."""
    return get_task(registered_batch_kind(config))


def check_trainable_model(model: Any, *, name: str = "model", where: str = "") -> None:
    """Raise PluginError unless ``model`` keeps the engine's model contract (statically).

    The contract (docs/plugins.md, "The model contract"): an ``nn.Module`` whose
    ``batch_kind`` (default ``"object"``) names a registered task, and that keeps what that
    task needs of it (:meth:`~prgcn_modules.engine.task.Task.contract_problems`). An object
    model (:class:`prgcn_modules.engine.train.TrainableModel`): a ``forward`` that takes
    ``(rgb_crop, choose, points, obj_index, crop_sizes=...)`` (:func:`forward_batch`) and
    returns an output with ``rotation`` ``(B, 3, 3)``, ``translation`` ``(B, 3)``,
    ``confidence`` ``(B, N)`` and ``refined`` (a PRNOutput or None); a ``loss(output,
    batch)`` returning a NamedTuple with ``total`` and ``pose``; ``prn`` (a module or None) —
    when a module, also ``prn_loss(prn_output, batch)``; ``discriminator`` (a module or None)
    — when a module, also ``discriminator_loss(refined, batch)``. A model of another kind
    keeps its task's contract instead (a frame model: ``forward_batch(batch)``,
    ``loss(output, batch)``, ``estimate_poses(output, batch)``). What is checked here: the
    type and what the task checks (signatures, attributes); the outputs are the model's to
    get right.

    Args:
        model: what a models-registry factory returned.
        name: the ``model.type`` it was built for, for the message.
        where: where the factory is defined and who registered it, for the message.
    """
    problems = []
    kind = getattr(model, "batch_kind", DEFAULT_TASK)
    if not isinstance(model, torch.nn.Module):
        problems.append(f"it is a {type(model).__name__}, not a torch.nn.Module")
    elif kind not in (kinds := task_names()):
        problems.append(f"its batch_kind is {kind!r}, not one of {list(kinds)}")
    else:
        problems += get_task(kind).contract_problems(model)
    if problems:
        source = f" ({where})" if where else ""
        raise PluginError(
            f"model.type {name!r}{source} does not keep the engine's model contract: "
            + "; ".join(problems)
            + ". See docs/plugins.md, 'The model contract'"
        )


#: The collated batch's keys a PRGCN-like model is called with (positional), then
#: ``crop_size`` as the ``crop_sizes`` keyword (see :func:`forward_batch`).
INPUT_KEYS = ("rgb_crop", "choose", "points", "obj_index")


def forward_batch(model: Any, batch: Mapping[str, torch.Tensor]) -> Any:
    """The model's output for a collated batch, as its task runs it
    (:meth:`~prgcn_modules.engine.task.Task.forward`); every engine call site runs the model
    through this.

    An object model is called as ``model(rgb_crop, choose, points, obj_index,
    crop_sizes=crop_size)``, so each crop's valid size (``batch["crop_size"]`` ``(B, 2)``, from
    :func:`prgcn_modules.data.samples.collate`) reaches the texture encoder and a sample's
    output does not depend on the padding its batch-mates impose (a batch without
    ``crop_size`` passes ``crop_sizes=None``: the whole crop valid). A frame model is called
    as ``model.forward_batch(batch)``.
    """
    return model_task(model).forward(model, batch)


def build_model(
    config: RunConfig, *, num_objects: int, texture_weights: bool = True
) -> torch.nn.Module:
    """The model ``config.model.type`` names, built from the ``model`` section.

    The models-registry entry (built-ins ``prgcn`` and ``dgcnn-baseline``, or a plugin's) is
    called with the section's other keys as keyword arguments, plus ``num_objects`` (from the
    dataset) and ``num_points`` (``data.num_points``) unless the factory takes neither (and no
    ``**kwargs``). Weights come from torch's generator: seed first. ``model.texture_weights``
    (a path, any model type) is not passed on: a torchvision ResNet-18 ``state_dict`` file
    loaded into the model's TextureEncoder(s) after building
    (:func:`~prgcn_modules.nn.texture.load_texture_weights`), unless ``texture_weights`` is
    False (a checkpoint's weights follow).

    Raises:
        UnknownModuleError: no model of that name (lists close matches and the plugins).
        ConfigError: the section contradicts the data, or holds a key the factory does not take.
        PluginError: the built model does not keep the engine's contract
            (:func:`check_trainable_model`).
    """
    from ..plugins import get_registry

    name = model_type(config.model)
    entry = get_registry("models").entry(name)
    options, from_data = _with_data_sizes(
        config.model, num_objects=num_objects, num_points=config.data.num_points
    )
    weights_path = options.pop("texture_weights", None)
    if weights_path is not None and not isinstance(weights_path, str | os.PathLike):
        raise ConfigError(
            f"model.texture_weights must be the path of a ResNet-18 state_dict file; got "
            f"{weights_path!r}"
        )
    try:
        parameters = inspect.signature(entry.obj).parameters.values()
    except (TypeError, ValueError):  # no signature to read: pass everything
        parameters = None
    if parameters is not None:
        accepted = {p.name for p in parameters if p.kind is not inspect.Parameter.VAR_POSITIONAL}
        if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters):
            for key in from_data - accepted:
                del options[key]
            unknown = sorted(set(options) - accepted)
            if unknown:
                import difflib

                hints = []
                for key in unknown:
                    close = difflib.get_close_matches(key, sorted(accepted), n=1)
                    hint = f" (did you mean model.{close[0]}?)" if close else ""
                    hints.append(f"model.{key}{hint}")
                raise ConfigError(
                    f"model.type {name!r} ({entry.describe()}) does not take "
                    f"{', '.join(hints)}; it takes {', '.join(sorted(accepted)) or 'no keys'}"
                )
    model = entry.obj(**options)
    check_trainable_model(model, name=name, where=entry.describe())
    if weights_path is not None and texture_weights:
        from ..nn.texture import load_texture_weights

        try:
            load_texture_weights(model, weights_path)
        except InputError as error:
            raise ConfigError(f"model.{error} (model.type {name!r})") from error
    return model


def _legacy_translation(config: RunConfig, weights: Mapping[str, Any]) -> RunConfig:
    """A coordinate-head PR-GCN saved before the per-point translation votes (2026-12-21) has
    no ``model.translation`` and no vote weights: it was a ``"fit"`` model, and loads as one
    (the new default, ``"offset"``, would miss the ``head.translation_head`` weights)."""
    model = config.model
    if (
        model.get("type", DEFAULT_MODEL_TYPE) == "prgcn"
        and model.get("head") == "coordinates"
        and "translation" not in model
        and isinstance(weights, Mapping)
        and not any("translation_head." in str(key) for key in weights)
    ):
        return replace(config, model={**model, "translation": "fit"})
    return config


# The PVN3D-style host's CPU sizing before it had these keys (2026-12-22): PVN3D's own widths
# and radii, and the output stride 8 of its RGB branch.
_PVN3D_LEGACY = {
    "radius_scale": 1.0,
    "head_channels": [1024, 512],
    "texture_output_stride": 8,
    "colour_skip": False,
}


def _legacy_pvn3d(config: RunConfig, weights: Mapping[str, Any]) -> RunConfig:
    """A PVN3D-style model saved before ``radius_scale``, ``head_channels``,
    ``texture_output_stride`` and ``colour_skip`` existed was built with PVN3D's values of them
    (1024-wide heads), and loads with those (today's CPU defaults would not fit its
    weights)."""
    model = config.model
    head = weights.get("net.seg_head.0.weight") if isinstance(weights, Mapping) else None
    if (
        str(model.get("type")) in ("pvn3d", "pvn3d+mmfgcn")
        and not any(key in model for key in _PVN3D_LEGACY)
        and head is not None
        and int(head.shape[0]) == _PVN3D_LEGACY["head_channels"][0]
    ):
        return replace(config, model={**model, **_PVN3D_LEGACY})
    return config


def load_trained_model(
    path: str | os.PathLike[str], *, device: torch.device | str = "cpu"
) -> tuple[torch.nn.Module, dict[str, Any], RunConfig]:
    """A model, its checkpoint content and run config from a checkpoint or exported model.

    Raises:
        CheckpointError: the file is not sound, lacks the config or the object list, or its
            weights do not fit the config's model.
    """
    path = Path(path)
    state = load_checkpoint(path, required=("model", "config", "objects"))
    try:
        config = config_from_dict(RunConfig, state["config"])
    except ConfigError as error:
        raise CheckpointError(f"checkpoint {path} holds an unusable config: {error}") from error
    config = _legacy_pvn3d(_legacy_translation(config, state["model"]), state["model"])
    objects = state["objects"]
    try:
        model = build_model(config, num_objects=len(objects["obj_ids"]), texture_weights=False)
    except UnknownModuleError as error:
        raise CheckpointError(
            f"checkpoint {path} holds a model.type that is not registered: {error}. "
            "Install the plugin that provides it"
        ) from error
    load_module_state(model, state["model"], name="model", source=path)
    model.to(device).eval()
    return model, state, config
