"""The ``scene`` task: models that eat one whole frame per sample (the PVN3D-style hosts).

Its models find the objects of a frame themselves: a
:class:`~prgcn_modules.data.scene.SceneSampleDataset` sample (``data.n_scene`` points of the
frame, FPS keypoints), batched by :func:`~prgcn_modules.data.scene.collate_scenes`, goes
through ``model.forward_batch(batch)``; ``model.estimate_poses(output, batch)`` votes one
pose per instance row, scored per object instance
(:func:`~prgcn_modules.engine.scene_scoring.evaluate_scene_model`). A trained model keeps its
voting targets (the objects' keypoints and centres) in its object list, so ``prgcn infer``
needs no dataset, and one with a semantic head segments frames for object models
(``eval.masks=segmenter:PATH``).

It sits above the engine because it needs the PVN3D-style host (``keypoint_table``,
``segment_frame``); the engine reaches it through the tasks registry only.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from ..engine.instances import InstanceMask, PoseResult, instance_errors, object_index
from ..engine.scene_scoring import evaluate_scene_model
from ..engine.scoring import evaluation_loader
from ..engine.task import Task, TaskEvaluation
from ..errors import ConfigError, InputError

__all__ = ["SceneTask", "scene_contract_problems"]


def scene_contract_problems(model: Any) -> list[str]:
    """What a scene model lacks: ``forward_batch(batch)``, ``loss(output, batch)``,
    ``estimate_poses(output, batch)``, and ``prn`` / ``discriminator`` None."""
    problems = []
    for method, call in (
        ("forward_batch", "forward_batch(batch)"),
        ("loss", "loss(output, batch)"),
        ("estimate_poses", "estimate_poses(output, batch)"),
    ):
        if not callable(getattr(model, method, None)):
            problems.append(f"it is a scene model but has no method {call}")
    for attribute in ("prn", "discriminator"):
        if getattr(model, attribute, None) is not None:
            problems.append(
                f"it is a scene model but its {attribute} is not None (the PRN phases train "
                "on object points; a scene model has none)"
            )
    return problems


class SceneTask(Task):
    """One whole frame per sample; the model finds, segments and votes the objects itself."""

    name = "scene"
    label = "scene model"
    finds_objects = True

    def dataset(self, bop: Any, data: Any, *, train: bool, seed: int) -> Any:
        """One scene sample per frame (``data.n_scene`` points; no augmentation)."""
        from ..data.scene import SceneSampleDataset

        return SceneSampleDataset(bop, n_scene=data.n_scene, seed=seed)

    def collate_fn(self) -> Callable[[list[Any]], dict[str, Any]]:
        """:func:`prgcn_modules.data.scene.collate_scenes`."""
        from ..data.scene import collate_scenes

        return collate_scenes

    def metadata(self, dataset: Any, bop: Any) -> dict[str, Any]:
        """The voting targets, ``keypoints`` and ``centres`` per object (for infer without the
        dataset)."""
        from ..adapters.pvn3d import keypoint_table

        keypoints, centres = keypoint_table(dataset.keypoints, bop.obj_ids)
        return {"keypoints": keypoints, "centres": centres}

    def contract_problems(self, model: Any) -> list[str]:
        return scene_contract_problems(model)

    def validation(self, batches, objects, *, config, bf16, samples, log_baseline):
        """The baseline scored (and logged) in the same pass as the first validation."""
        from ..engine.baseline import baseline_predictor

        pending = [baseline_predictor(objects["mean_rotations"])]

        def score(model: torch.nn.Module):
            device = next(model.parameters()).device
            result = evaluate_scene_model(
                model,
                batches,
                objects=objects,
                device=device,
                bf16=bf16,
                config=config,
                baseline=pending.pop() if pending else None,
            )
            if result.baseline is not None:
                log_baseline(result.baseline, len(result.records))
            return result.report

        return score

    def evaluate(self, model, bop, dataset, *, objects, config, baseline, device, print_fn):
        """Every object instance of every frame (the BOP19 targets' only, when the split has
        ``test_targets_bop19.json``); one the model does not find is a failure."""
        from ..engine.config import detections_path, segmenter_path

        masks = config.eval.masks
        if segmenter_path(masks) is not None or detections_path(masks) is not None:
            raise ConfigError(
                f"eval.masks={masks!r} applies to object models (it replaces the masks their "
                "crops come from); a scene model segments the frame itself: use eval.masks=gt"
            )
        targets = None
        if bop.targets is not None:
            targets = {}
            for t in bop.targets:
                key = (int(t.scene_id), int(t.im_id), int(t.obj_id))
                targets[key] = targets.get(key, 0) + int(t.inst_count)
            print_fn(f"test_targets_bop19.json: only its {len(bop.targets)} targets are scored")
        loader = evaluation_loader(dataset, config, self.collate_fn())
        if config.eval.add_points == "models_eval":
            raise ConfigError(
                "eval.add_points=models_eval applies to object models; a scene model is "
                "scored on its checkpoint's model points"
            )
        result = evaluate_scene_model(
            model,
            loader,
            objects=objects,
            device=device,
            bf16=config.train.bf16,
            config=config.eval,
            object_names=dict(zip(objects["obj_ids"], objects["names"], strict=True)),
            baseline=baseline,
            targets=targets,
        )
        return TaskEvaluation(
            result,
            "the scene model's own segmentation",
            ground_truth=False,
            finder="scene model",
        )

    def estimate(
        self,
        model,
        objects,
        rgb,
        depth,
        K,
        instances,
        *,
        num_points,
        device="cpu",
        bf16=False,
        seed=0,
        n_scene=2048,
    ) -> tuple[list[PoseResult], list[dict[str, Any]]]:
        """One pass over the frame's scene cloud (``n_scene`` points), a vote per object (every
        object of the checkpoint when ``instances`` is None); the masks are not used."""
        from ..data.scene import scene_points

        if "keypoints" not in objects or "centres" not in objects:
            raise InputError(
                "this scene model's checkpoint has no objects['keypoints'] / ['centres'] (the "
                "voting targets, saved by `prgcn train` of this version): retrain or re-export it"
            )
        if instances is None:
            instances = [
                InstanceMask(np.zeros((0, 0), dtype=bool), int(obj_id), "scene model")
                for obj_id in objects["obj_ids"]
            ]
        indices = [object_index(objects, instance.obj_id) for instance in instances]
        found = scene_points(rgb, depth, K, rng=np.random.default_rng(seed), n_scene=n_scene)
        reason = "too_few_points"
        results: list[PoseResult] = []
        if found is not None:
            choose, points, colours, _ = found
            device = torch.device(device)
            image = torch.from_numpy(np.asarray(rgb, dtype=np.float32) / 255).permute(2, 0, 1)
            rows = torch.tensor(indices, dtype=torch.int64)
            keypoints = torch.as_tensor(objects["keypoints"], dtype=torch.float32)
            centres = torch.as_tensor(objects["centres"], dtype=torch.float32)
            batch = {
                "rgb": image[None],
                "points": torch.from_numpy(points)[None],
                "choose": torch.from_numpy(choose)[None],
                "colours": torch.from_numpy(colours)[None],
                "obj_index": rows[None],
                "keypoints": keypoints[rows][None],
                "centres": centres[rows][None],
                "num_instances": torch.tensor([len(indices)]),
            }
            batch = {key: value.to(device) for key, value in batch.items()}
            model.eval()
            with torch.inference_mode():
                poses = model.estimate_poses(model.forward_batch(batch), batch)
            reason = "not_found"
        skipped = []
        for row, (index, instance) in enumerate(zip(indices, instances, strict=True)):
            if found is None or not bool(poses.found[0, row]):
                obj_id = int(objects["obj_ids"][index])
                skipped.append({"obj_id": obj_id, "mask": instance.source, "reason": reason})
                continue
            rotation = poses.rotation[0, row].double().cpu().numpy()
            translation = poses.translation[0, row].double().cpu().numpy()
            results.append(
                PoseResult(
                    obj_id=int(objects["obj_ids"][index]),
                    name=str(objects["names"][index]),
                    rotation=rotation,
                    translation=translation,
                    score=float(poses.score[0, row]),
                    source=instance.source,
                    **instance_errors(instance, rotation, translation, objects["points"][index]),
                    gt_rotation=instance.rotation,
                    gt_translation=instance.translation,
                )
            )
        return results, skipped

    def segmenter(self, model: Any, config: Any) -> Callable[..., Any] | None:
        """For a PVN3D-style model (a semantic head):
        :func:`~prgcn_modules.adapters.pvn3d.segment_frame` on the run's ``data.n_scene``
        points (labels spread to every valid pixel, ``fill="nearest"``); else None."""
        from ..adapters.pvn3d import PVN3DPoseModel, segment_frame

        if not isinstance(model, PVN3DPoseModel):
            return None
        n_scene, seed = config.data.n_scene, config.train.seed

        def segment(rgb, depth, K) -> torch.Tensor:
            return segment_frame(model, rgb, depth, K, n_scene=n_scene, seed=seed)

        return segment
