"""The engine's ``prgcn`` subcommands: ``train``, ``eval``, ``infer``, ``demo``, ``bench``,
``export``.

:data:`ENGINE_COMMANDS` lists them as ``(name, help, configure, run)``; ``prgcn_modules.cli``
turns each into one of its subcommands, like the data commands: ``configure`` adds the
arguments to a parser, ``run(args)`` returns the exit status.
Configuration is a YAML/JSON file (``--config``) plus ``--set key.sub=value`` overrides (see
:mod:`prgcn_modules.engine.config`); a few frequent settings have their own option
(``--output``, ``--data``), applied after the file and before ``--set``.

docs/engine.md documents every command with examples.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..io import check_writable_folder

__all__ = ["ENGINE_COMMANDS"]


def _add_config_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="a YAML or JSON run configuration (nesting as RunConfig), or a shipped recipe "
        "by name (demo, demo-quick, lmo; docs/engine.md, Recipes)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one setting, e.g. --set train.epochs=10 --set train.optim.lr=3e-4 "
        "(repeatable; values are read as YAML)",
    )


def _shortcut_overrides(args: argparse.Namespace) -> list[str]:
    extra = []
    if getattr(args, "output", None) is not None:
        extra.append(f"output_dir={args.output}")
    if getattr(args, "data", None) is not None:
        extra.append(f"data.root={args.data}")
    return extra + list(args.overrides)


# -- train ---------------------------------------------------------------------------------------


def _configure_train(parser: argparse.ArgumentParser) -> None:
    _add_config_options(parser)
    parser.add_argument(
        "--data",
        type=Path,
        default=None,
        metavar="DIR",
        help="a BOP dataset folder (default: generate the synthetic dataset of data.synth)",
    )
    parser.add_argument(
        "--output",
        "-o",
        type=Path,
        default=None,
        metavar="DIR",
        help="output folder (default: output_dir of the config, out/prgcn)",
    )
    parser.add_argument(
        "--resume",
        nargs="?",
        const="auto",
        default=None,
        metavar="CHECKPOINT",
        help="resume from a checkpoint file or folder; without a value, from the newest "
        "sound checkpoint in OUTPUT/checkpoints (a fresh start when there is none)",
    )
    parser.epilog = (
        "Multi-GPU / multi-node: torchrun --nproc_per_node=K -m prgcn_modules.cli train ... "
        "(train.batch_size is the global batch; only rank 0 writes files)."
    )


def _run_train(args: argparse.Namespace) -> int:
    from .config import load_config
    from .train import TrainingInterrupted, run_training

    config = load_config(args.config, overrides=_shortcut_overrides(args))
    check_writable_folder(config.output_dir, what="output folder (output_dir)")
    try:
        summary, _ = run_training(
            config, resume=args.resume, command=sys.argv, fresh_folder=args.resume is None
        )
    except TrainingInterrupted as stop:
        print(f"prgcn train: {stop}", file=sys.stderr, flush=True)
        return 128 + stop.signum
    return 0 if summary is not None else 1


# -- eval ----------------------------------------------------------------------------------------


def _configure_eval(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "checkpoint",
        type=Path,
        metavar="CHECKPOINT",
        help="a trained model: OUT/model.pt, a checkpoint file, or a run folder",
    )
    parser.add_argument(
        "--data",
        type=Path,
        default=None,
        metavar="DIR",
        help="the BOP dataset to evaluate on (default: the run's dataset)",
    )
    parser.add_argument(
        "--split", default=None, help="the split folder (default: data.eval_split, 'test')"
    )
    parser.add_argument(
        "--output",
        "-o",
        type=Path,
        default=None,
        metavar="DIR",
        help="where the report goes (default: eval/ next to the checkpoint)",
    )
    parser.add_argument("--device", default="cpu", help="cpu (default) or cuda[:i]")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a setting of the run's config, e.g. --set eval.max_samples=100",
    )


def _run_eval(args: argparse.Namespace) -> int:
    from .checkpoint import resolve_model_file
    from .config import apply_overrides, config_from_dict, config_to_dict
    from .evaluate import run_evaluation
    from .models import load_trained_model
    from .runlog import write_run_info

    model_file = resolve_model_file(args.checkpoint)
    output = check_writable_folder(
        args.output or model_file.parent / "eval", what="--output folder"
    )
    model, state, config = load_trained_model(model_file, device=args.device)
    if args.overrides:
        config = config_from_dict(
            type(config), apply_overrides(config_to_dict(config), args.overrides)
        )
    root = args.data
    if root is None and config.data.root is None:
        saved = state.get("dataset", {}).get("root")
        root = Path(saved) if saved and Path(saved).is_dir() else None  # None: regenerate
    write_run_info(
        output,
        config,
        seed=config.train.seed,
        command=sys.argv,
        extra={"checkpoint": str(model_file), "dataset_root": str(root or "")},
    )
    result = run_evaluation(
        model=model,
        objects=state["objects"],
        config=config,
        dataset_root=root,
        split=args.split,
        output_dir=output,
        device=args.device,
        missing_ok=False,
    )
    return 0 if result is not None else 1


# -- infer ---------------------------------------------------------------------------------------


def _configure_infer(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "checkpoint",
        type=Path,
        metavar="CHECKPOINT",
        help="a trained model: OUT/model.pt, a checkpoint file, or a run folder",
    )
    frame = parser.add_argument_group("an RGB-D frame")
    frame.add_argument("--rgb", type=Path, help="colour image (png/jpg)")
    frame.add_argument(
        "--depth",
        type=Path,
        help="depth: 16-bit PNG or .npy (value x depth scale = mm; a float .npy with no "
        "stated scale is metres)",
    )
    frame.add_argument(
        "--depth-scale",
        type=float,
        default=None,
        help="BOP depth scale, mm per depth unit (default: the camera file's depth_scale, "
        "else 1.0 for a PNG)",
    )
    frame.add_argument(
        "--camera",
        default=None,
        metavar="K",
        help="intrinsics: 'fx,fy,cx,cy', a BOP camera.json or a scene_camera.json (with "
        "--image); a file's depth_scale is used",
    )
    frame.add_argument(
        "--mask",
        action="append",
        default=[],
        metavar="FILE=OBJ",
        help="an instance mask and its object (BOP id or name); repeat per instance. Without "
        "any: a scene model (pvn3d) looks for every object it knows; an object model needs "
        "--segmenter",
    )
    frame.add_argument(
        "--segmenter",
        type=Path,
        default=None,
        metavar="SEG",
        help="an object model's masks from a trained pvn3d run folder or its model.pt (as "
        "eval.masks=segmenter:PATH): one instance per object whose mask is big enough",
    )
    frame.add_argument(
        "--min-mask-pixels",
        type=int,
        default=50,
        metavar="N",
        help="with --segmenter: an object whose predicted mask has fewer pixels is not found "
        "(default 50)",
    )
    bop = parser.add_argument_group("or a BOP frame (masks from mask_visib, GT for errors)")
    bop.add_argument("--bop", type=Path, default=None, metavar="ROOT", help="BOP dataset folder")
    bop.add_argument("--split", default="test")
    bop.add_argument("--scene", type=int, default=None)
    bop.add_argument("--image", type=int, default=None)
    parser.add_argument(
        "--output",
        "-o",
        type=Path,
        default=Path("out/infer"),
        metavar="DIR",
        help="where poses.json and overlay.png go (default out/infer)",
    )
    parser.add_argument(
        "--draw",
        choices=("outline", "points", "box", "both"),
        default="both",
        help="what the overlay shows beside the outlines (estimate in its colour, ground truth "
        "in white): the posed model points, the 3D box, both, or only the outlines "
        "(default both)",
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=0, help="point-selection seed")


def _run_infer(args: argparse.Namespace) -> int:
    from ..errors import InputError
    from .checkpoint import resolve_model_file
    from .infer import (
        InstanceMask,
        bop_frame_instances,
        read_camera,
        read_depth,
        read_mask,
        read_rgb,
        run_inference,
    )

    model_file = resolve_model_file(args.checkpoint)
    check_writable_folder(args.output, what="--output folder")
    unusable: list[dict] = []
    if args.segmenter is not None and args.bop is not None:
        raise InputError(
            "--segmenter applies to an --rgb/--depth/--camera frame; a --bop frame's masks are "
            "its mask_visib"
        )
    if args.bop is not None:
        if args.scene is None or args.image is None:
            raise InputError("--bop needs --scene and --image")
        rgb, depth, K, instances = bop_frame_instances(
            args.bop, args.split, args.scene, args.image, skipped=unusable
        )
        source = {
            "bop": str(args.bop),
            "split": args.split,
            "scene_id": args.scene,
            "im_id": args.image,
        }
    else:
        if args.rgb is None or args.depth is None or args.camera is None:
            raise InputError(
                "give --rgb, --depth, --camera and at least one --mask FILE=OBJ, or "
                "--segmenter SEG for an object model, or no mask for a scene model "
                "(or --bop ROOT --scene S --image I)"
            )
        rgb = read_rgb(args.rgb)
        camera = read_camera(args.camera, im_id=args.image)
        scale = args.depth_scale if args.depth_scale is not None else camera.depth_scale
        depth = read_depth(args.depth, depth_scale=scale)
        K = camera.K
        instances = [] if args.mask else None
        for spec in args.mask:
            path, sep, obj = spec.rpartition("=")
            if not sep or not path or not obj:
                raise InputError(f"--mask must be FILE=OBJ (a BOP id or name); got {spec!r}")
            instances.append(
                InstanceMask(read_mask(path), int(obj) if obj.isdigit() else obj, path)
            )
        source = {"rgb": str(args.rgb), "depth": str(args.depth)}
    content = run_inference(
        model_file,
        output_dir=args.output,
        rgb=rgb,
        depth=depth,
        K=K,
        instances=instances,
        segmenter=args.segmenter,
        min_mask_pixels=args.min_mask_pixels,
        device=args.device,
        draw=args.draw,
        seed=args.seed,
        source=source,
        skipped=unusable,
    )
    for item in content["instances"]:
        extra = f", ADD {item['add'] * 100:.2f} cm" if item.get("add") is not None else ""
        t = ", ".join(f"{v:.3f}" for v in item["t"])
        print(
            f"{item['name']} (id {item['obj_id']}): t = ({t}) m, score {item['score']:.3f}{extra}"
        )
    for item in content["skipped"]:
        pixels = f" (mask of {item['pixels']} pixels)" if "pixels" in item else ""
        print(f"skipped obj {item['obj_id']} ({item['mask']}): {item['reason']}{pixels}")
    print(
        f"poses: {content['files']['poses']}; overlay: {content['files']['overlay']}"
        + (f"; masks: {content['files']['masks']}" if "masks" in content["files"] else "")
    )
    return 0


# -- demo ----------------------------------------------------------------------------------------


def _configure_demo(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--quick",
        action="store_true",
        help="a smoke run in about a minute (tiny dataset, a few steps) instead of ~10 minutes",
    )
    parser.add_argument(
        "--output",
        "-o",
        type=Path,
        default=None,
        metavar="DIR",
        help="output folder (default out/demo, --quick: out/demo-quick)",
    )
    _add_config_options(parser)


def _run_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    run_demo(quick=args.quick, config_path=args.config, overrides=_shortcut_overrides(args))
    return 0


# -- bench ---------------------------------------------------------------------------------------


def _configure_bench(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--batch-size", type=int, default=32, help="samples per step (32)")
    parser.add_argument("--steps", type=int, default=4, help="timed steps (4)")
    parser.add_argument("--warmup", type=int, default=1, help="untimed first steps (1)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (2)")
    parser.add_argument(
        "--scripts",
        action="store_true",
        help="also run the repository's benchmarks/*.py (source checkout only)",
    )
    parser.add_argument(
        "--paper-model",
        action="store_true",
        help="the paper's model sizes (M=512, k=30, d=512) instead of the demo's",
    )
    _add_config_options(parser)


def _run_bench(args: argparse.Namespace) -> int:
    from .bench import benchmark_scripts, benchmark_training, run_scripts
    from .config import load_config
    from .demo import DEMO_CONFIG
    from .models import model_type

    base = {key: value for key, value in DEMO_CONFIG.items() if key != "train"}
    without_model = {key: value for key, value in base.items() if key != "model"}
    # the demo's model sizes are PR-GCN's keys: another model.type starts from its own defaults
    chosen = load_config(args.config, base=without_model, overrides=args.overrides)
    if args.paper_model or model_type(chosen.model) != "prgcn":
        base = without_model
    config = load_config(args.config, base=base, overrides=args.overrides)
    benchmark_training(
        config,
        batch_size=args.batch_size,
        steps=args.steps,
        warmup=args.warmup,
        threads=args.threads,
    )
    if args.scripts:
        scripts = benchmark_scripts()
        if not scripts:
            print("no benchmarks/*.py next to the package (installed, not a source checkout)")
            return 0
        return 1 if run_scripts(scripts) else 0
    return 0


# -- export --------------------------------------------------------------------------------------


def _configure_export(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "source",  # not "run": the parser's default "run" is the command's function
        type=Path,
        metavar="RUN",
        help="a trained model: a run folder, OUT/model.pt or a checkpoint file",
    )
    parser.add_argument(
        "--format",
        choices=("pt2", "onnx"),
        default="onnx",
        help="pt2: a torch.export program (torch.export.load); onnx: an ONNX file for "
        "onnxruntime (needs the 'export' extra). Default onnx",
    )
    parser.add_argument(
        "--output",
        "-o",
        type=Path,
        default=None,
        metavar="FILE",
        help="the file to write (default model.pt2 / model.onnx beside the weights)",
    )
    parser.add_argument(
        "--crop-size",
        type=int,
        nargs=2,
        default=(64, 64),
        metavar=("H", "W"),
        help="the RGB crop size the exported model takes (static; default 64 64)",
    )
    parser.add_argument(
        "--static-batch",
        action="store_true",
        help="record the batch size of the example (2) instead of a dynamic batch",
    )


def _run_export(args: argparse.Namespace) -> int:
    from .export import export_run

    result = export_run(
        args.source,
        format=args.format,
        output=args.output,
        crop_size=tuple(args.crop_size),
        dynamic_batch=not args.static_batch,
    )
    print(f"wrote {result.path} ({result.format}, exported in {result.seconds:.1f} s)")
    print(result.signature.format())
    return 0


ENGINE_COMMANDS = (
    (
        "train",
        "train PR-GCN on a BOP dataset or a generated one (torchrun for many GPUs)",
        _configure_train,
        _run_train,
    ),
    (
        "eval",
        "evaluate a trained model: ADD(-S), ADD-S AUC, <2 cm tables, plots, BOP19 CSV",
        _configure_eval,
        _run_eval,
    ),
    (
        "infer",
        "estimate poses on one RGB-D frame (masks given, a segmenter's, or a scene model's "
        "own): JSON + overlay PNG",
        _configure_infer,
        _run_infer,
    ),
    (
        "demo",
        "generate a small synthetic dataset, train briefly, evaluate, report",
        _configure_demo,
        _run_demo,
    ),
    (
        "bench",
        "training throughput (samples/s at batch 32) and where the time goes",
        _configure_bench,
        _run_bench,
    ),
    (
        "export",
        "export a trained model to a torch.export program (.pt2) or ONNX, print its signature",
        _configure_export,
        _run_export,
    ),
)
