"""Tasks: what the engine does differently for each kind of model, in one object per kind.

A model eats one kind of batch: one cropped object per sample (the ``object`` task, the
default), one whole frame per sample (``scene``, the PVN3D-style hosts), or a kind a plugin
adds. Everything that depends on the kind — the samples, their collate, the model contract,
the training forward, the per-epoch validation, the evaluation, the estimation on one frame,
the metadata saved with a trained model — is a method of its :class:`Task`. The engine looks
the task up in the ``tasks`` registry (:mod:`prgcn_modules.plugins`) by the name a model (and
its models-registry factory) gives in its ``batch_kind`` attribute, and calls it; it never
branches on the name.

- :class:`Task` — the interface (and the defaults a kind may keep);
- :class:`TaskEvaluation` — what :meth:`Task.evaluate` hands back to ``prgcn eval``;
- :func:`get_task`, :func:`task_names`, :func:`check_task_name`, :func:`model_task` — the
  lookups.

The object task is :class:`prgcn_modules.engine.object_task.ObjectTask`; the built-in plugin
(:mod:`prgcn_modules.builtin`) registers it and the scene task. docs/plugins.md, "A new model
kind", writes a kind from scratch.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

from ..errors import PluginError

__all__ = [
    "DEFAULT_TASK",
    "Task",
    "TaskEvaluation",
    "task_names",
    "check_task_name",
    "get_task",
    "model_task",
]

#: The task of a model (or factory) without a ``batch_kind`` attribute: old checkpoints and
#: third-party models are object models.
DEFAULT_TASK = "object"


class TaskEvaluation(NamedTuple):
    """What a task's evaluation hands back to ``prgcn eval`` (:meth:`Task.evaluate`).

    Attributes:
        result: the scores (:class:`~prgcn_modules.engine.scoring.EvaluationResult`).
        masks: where the object masks came from, for the report (``"ground truth
            (mask_visib): ..."``, ``"a segmenter's (PATH)"``, ...).
        ground_truth: the masks were the ground truth's (the BOP CSV is named
            ``prgcn-gtmasks_...``: not a BOP challenge result).
        finder: who found the objects (``"scene model"``, ``"segmenter masks (PATH)"``) when
            the objects could be missed, for the line that counts the misses; None when they
            were given.
        unserved: ``(frame, instance)`` of the BOP19 targets left without an estimate (failures
            in the BOP19 scores).
        detector_time: ``{(scene_id, im_id): seconds}`` a detector took per image, added to
            the estimates' times.
    """

    result: Any
    masks: str
    ground_truth: bool = True
    finder: str | None = None
    unserved: Sequence[tuple[Any, Any]] = ()
    detector_time: Mapping[tuple[int, int], float] = {}


class Task:
    """One kind of model: what the engine does differently for it.

    A subclass is registered in the ``tasks`` registry under :attr:`name` (the
    ``prgcn_register_tasks`` hook) and built with no argument. Methods it does not override
    raise :class:`NotImplementedError` naming the task and the method, or keep the default
    written here.

    Attributes:
        name: the registry name, the ``batch_kind`` of its models.
        label: how messages name its models (``"object model"``).
        finds_objects: the model finds the objects of a frame itself (no masks are given to
            it, a segmenter or detections do not apply, and what it does not find is counted).
    """

    name: str = ""
    label: str = "model"
    finds_objects: bool = False

    def _missing(self, method: str) -> NotImplementedError:
        return NotImplementedError(
            f"the task {self.name or type(self).__name__!r} ({type(self).__qualname__}) does "
            f"not implement {method}"
        )

    # ---------------------------------------------------------------- data

    def dataset(self, bop: Any, data: Any, *, train: bool, seed: int) -> Any:
        """The samples its models eat, from a BOP split (``bop``, a
        :class:`~prgcn_modules.data.bop.BopDataset`) and the run's ``data`` section; ``train``
        asks for the training samples (augmented where the kind augments)."""
        raise self._missing("dataset(bop, data, train=..., seed=...)")

    def collate_fn(self) -> Callable[[list[Any]], dict[str, Any]]:
        """The function that batches its samples into the dict of tensors the model eats."""
        raise self._missing("collate_fn()")

    def metadata(self, dataset: Any, bop: Any) -> dict[str, Any]:
        """Entries added to the object list a trained model is saved with (``objects``), from
        the training samples; ``prgcn infer`` and ``prgcn eval`` read them back. None by
        default."""
        return {}

    # ---------------------------------------------------------------- the model

    def contract_problems(self, model: Any) -> list[str]:
        """What ``model`` (an ``nn.Module``) lacks of the contract its kind needs, one
        sentence per problem (``"it has no method loss(output, batch)"``); empty when it keeps
        it. Checked when the engine builds a model."""
        return []

    def forward(self, model: Any, batch: Mapping[str, Any]) -> Any:
        """The model's output for a collated batch (training, validation, evaluation).
        Default: ``model.forward_batch(batch)``."""
        return model.forward_batch(batch)

    # ---------------------------------------------------------------- scoring

    def validation(
        self,
        batches: list[Any],
        objects: Mapping[str, Any],
        *,
        config: Any,
        bf16: bool,
        samples: int,
        log_baseline: Callable[[Any, int], None],
    ) -> Callable[[Any], Any]:
        """``score(model) -> report`` over the collated validation ``batches`` (a
        :class:`~prgcn_modules.report.PoseReport`, each call); ``log_baseline(report,
        count)`` is called once with the trivial baseline's report on the same samples
        (``objects["mean_rotations"]``). ``samples``: how many samples the batches hold;
        ``config``: the run's ``eval`` section."""
        raise self._missing("validation(batches, objects, ...)")

    def evaluate(
        self,
        model: Any,
        bop: Any,
        dataset: Any,
        *,
        objects: Mapping[str, Any],
        config: Any,
        baseline: Any,
        device: Any,
        print_fn: Callable[[str], None],
    ) -> TaskEvaluation:
        """Score ``model`` on ``dataset`` (this task's samples of the split ``bop``) for
        ``prgcn eval``: one record and one estimate per object instance.

        Args:
            objects: the checkpoint's object list.
            config: the run config (``data``, ``eval``, ``train.bf16``, ``train.seed``).
            baseline: the trivial baseline's predictor, or None.
        """
        raise self._missing("evaluate(model, bop, dataset, ...)")

    # ---------------------------------------------------------------- one frame

    def estimate(
        self,
        model: Any,
        objects: Mapping[str, Any],
        rgb: Any,
        depth: Any,
        K: Any,
        instances: Sequence[Any] | None,
        *,
        num_points: int,
        device: Any = "cpu",
        bf16: bool = False,
        seed: int = 0,
        n_scene: int = 2048,
    ) -> tuple[list[Any], list[dict[str, Any]]]:
        """The poses of one RGB-D frame's instances (``prgcn infer``;
        :func:`prgcn_modules.engine.infer.estimate_poses` has the arguments): ``(results,
        skipped)``."""
        raise self._missing("estimate(model, objects, rgb, depth, K, instances, ...)")

    def segmenter(self, model: Any, config: Any) -> Callable[..., Any] | None:
        """``segment(rgb, depth, K) -> (O, H, W)`` bool masks, one per object of the model's
        checkpoint, when its models segment a frame (``eval.masks=segmenter:PATH``, ``prgcn
        infer --segmenter``); None (the default) when they do not."""
        return None


def task_names() -> tuple[str, ...]:
    """The registered batch kinds (the tasks registry's names), sorted."""
    from ..plugins import get_registry

    return tuple(get_registry("tasks").list())


def check_task_name(kind: Any, name: str = "batch_kind") -> str:
    """``kind`` if a task of that name is registered, else a PluginError naming ``name``."""
    names = task_names()
    if kind not in names:
        raise PluginError(f"{name} must be one of {list(names)}; got {kind!r}")
    return kind


def get_task(kind: str, name: str = "batch_kind") -> Task:
    """The task registered as ``kind`` (a new instance of its class).

    Raises:
        PluginError: no task of that name (the message names ``name`` and the tasks).
    """
    from ..plugins import get_registry

    return get_registry("tasks").get(check_task_name(kind, name))()


def model_task(model: Any) -> Task:
    """The task of ``model``: the one its ``batch_kind`` names (default ``"object"``)."""
    kind = getattr(model, "batch_kind", DEFAULT_TASK)
    return get_task(kind, f"{type(model).__name__}.batch_kind")

