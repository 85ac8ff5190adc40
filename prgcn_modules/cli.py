"""The ``prgcn`` command line (console script ``prgcn = prgcn_modules.cli:main``).

Subcommands::

    prgcn synth --out DIR --scenes N --seed S [...]     generate a synthetic BOP dataset
    prgcn render-depth INPUT_DIR OUTPUT_DIR [...]       complete a BOP dataset that lacks
                                                        depth and masks (e.g. real LM-O)
    prgcn train | eval | infer | demo | bench | export  the engine's commands
                                                        (prgcn_modules.engine.commands)
    prgcn plugins                                       loaded plugins, registered names
    prgcn study NAME [...]                              rerun a paper table (engine.study)

Each subcommand is one :class:`Subcommand` in :data:`SUBCOMMANDS`: a function that adds its
arguments to an ``argparse`` parser and a function that runs it and returns the exit code.
A new subcommand (``train``, ``eval``, ``demo``, ...) is one more entry.

Errors: a :class:`~prgcn_modules.errors.PrgcnError` prints ``prgcn <command>: error: ...``
on stderr, without a traceback, and exits with status 2 (as argparse does for a bad option).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from .engine.commands import ENGINE_COMMANDS
from .errors import PrgcnError
from .plugins import PLUGINS_COMMAND

__all__ = ["Subcommand", "SUBCOMMANDS", "build_parser", "main"]

EXIT_USAGE = 2


@dataclass(frozen=True)
class Subcommand:
    """One ``prgcn`` subcommand.

    Attributes:
        name: the word after ``prgcn``.
        help: one line for ``prgcn --help``.
        configure: adds the subcommand's arguments to its parser.
        run: runs it with the parsed arguments; returns the exit status.
    """

    name: str
    help: str
    configure: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"expected a positive integer; got {text!r}") from error
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer; got {value}")
    return value


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0; got {text!r}") from error
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0; got {value}")
    return value


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1); got {text!r}") from error
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1); got {value}")
    return value


# -- synth -------------------------------------------------------------------------------------


def _configure_synth(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        required=True,
        type=Path,
        metavar="DIR",
        help="output folder (a folder from an earlier run resumes)",
    )
    parser.add_argument(
        "--scenes",
        required=True,
        type=_positive_int,
        metavar="N",
        help="number of scenes over both splits",
    )
    parser.add_argument(
        "--seed",
        type=_non_negative_int,
        default=0,
        metavar="S",
        help="random seed; fixes every file (default 0)",
    )
    parser.add_argument(
        "--frames-per-scene",
        type=_positive_int,
        default=10,
        metavar="F",
        help="camera views per scene (default 10)",
    )
    parser.add_argument(
        "--objects-per-frame",
        type=_positive_int,
        default=4,
        metavar="K",
        help="objects on the table of each scene (default 4)",
    )
    parser.add_argument("--width", type=_positive_int, default=640, help="image width, px")
    parser.add_argument("--height", type=_positive_int, default=480, help="image height, px")
    parser.add_argument(
        "--models",
        type=Path,
        default=None,
        metavar="DIR",
        help="a BOP models/ folder to use instead of the built-in meshes "
        "(e.g. ../shared/data/bop/lmo/models)",
    )
    split = parser.add_mutually_exclusive_group()
    split.add_argument(
        "--split-fraction",
        type=_fraction,
        default=None,
        metavar="F",
        help="fraction of test scenes (default 0.25)",
    )
    split.add_argument(
        "--test-scenes",
        type=_non_negative_int,
        default=None,
        metavar="N",
        help="number of test scenes instead (the first N)",
    )
    parser.add_argument(
        "--no-noise",
        action="store_true",
        help="write the clean rendered depth (no sensor-noise model)",
    )
    parser.add_argument(
        "--workers",
        type=_positive_int,
        default=1,
        help="processes generating scenes in parallel (default 1)",
    )
    parser.add_argument(
        "--worker-retries",
        type=_non_negative_int,
        default=1,
        metavar="R",
        help="times the scenes of a worker process that died are generated again (default 1)",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run_synth(args: argparse.Namespace) -> int:
    """``prgcn synth``: :func:`prgcn_modules.data.synth.generate_dataset`."""
    from .data.synth import TEST_SPLIT, TRAIN_SPLIT, generate_dataset

    started = time.perf_counter()
    root = generate_dataset(
        args.out,
        num_scenes=args.scenes,
        frames_per_scene=args.frames_per_scene,
        seed=args.seed,
        objects_per_frame=args.objects_per_frame,
        width=args.width,
        height=args.height,
        models_dir=args.models,
        split_fraction=args.split_fraction,
        test_scenes=args.test_scenes,
        noise=not args.no_noise,
        workers=args.workers,
        worker_retries=args.worker_retries,
        progress=not args.no_progress,
    )
    counts = {
        split: sum(1 for p in (root / split).glob("*/scene_gt.json"))
        if (root / split).is_dir()
        else 0
        for split in (TRAIN_SPLIT, TEST_SPLIT)
    }
    print(
        f"synthetic BOP dataset at {root}: {counts[TRAIN_SPLIT]} train and "
        f"{counts[TEST_SPLIT]} test scenes of {args.frames_per_scene} frames "
        f"({time.perf_counter() - started:.1f} s)"
    )
    return 0


# -- render-depth ------------------------------------------------------------------------------


def _configure_render_depth(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "input_dir",
        type=Path,
        metavar="INPUT_DIR",
        help="a BOP dataset with rgb, poses and meshes (read only)",
    )
    parser.add_argument(
        "output_dir",
        type=Path,
        metavar="OUTPUT_DIR",
        help="a new folder for the completed copy (not INPUT_DIR or inside it)",
    )
    parser.add_argument(
        "--seed",
        type=_non_negative_int,
        default=0,
        metavar="S",
        help="seed of the depth noise (default 0)",
    )
    parser.add_argument(
        "--no-noise",
        action="store_true",
        help="write the clean rendered depth (no sensor-noise model)",
    )
    parser.add_argument(
        "--pixel-offset",
        type=float,
        default=None,
        metavar="O",
        help="rays through pixel (u+O, v+O); default 0 (OpenCV pixel centres); "
        "0.5 reproduces the BOP toolkit's rendered annotation exactly",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run_render_depth(args: argparse.Namespace) -> int:
    """``prgcn render-depth``: :func:`prgcn_modules.data.completion.complete_dataset`."""
    from .data.completion import complete_dataset
    from .data.render import PIXEL_CENTER_OFFSET
    from .io import check_writable_folder

    check_writable_folder(args.output_dir, what="OUTPUT_DIR")
    summary = complete_dataset(
        args.input_dir,
        args.output_dir,
        seed=args.seed,
        noise=not args.no_noise,
        pixel_offset=PIXEL_CENTER_OFFSET if args.pixel_offset is None else args.pixel_offset,
        progress=not args.no_progress,
    )
    print(summary.format())
    return 0


# -- study -------------------------------------------------------------------------------------

_STUDY_NAMES = ("ablation", "generalization", "segmentation", "prn-loss")  # configs/studies

_STUDY_EPILOG = """studies (configs/studies/*.yaml; prgcn study --list shows each one's variants
and the paper's numbers):
  ablation        Table 5: DGCNN baseline, + PRN, + MMF-GCN, full PR-GCN; ADD(-S)
  generalization  Table 6: DenseFusion-style and PVN3D-style hosts with and without PRN /
                  MMF-GCN; ADD-S AUC and ADD-S < 2 cm
  segmentation    Table 7: PR-GCN and DenseFusion with GT masks and PVN3D-segmenter masks
  prn-loss        Table 8: without PRN, PRN-SR, PRN-MR; ADD-S AUC and ADD-S < 2 cm
A study file of one's own (the same keys) runs as prgcn study FILE.yaml.

Each (variant, seed) is one engine training run in OUT/VARIANT/seed-S; rerunning the same
command keeps finished runs and resumes an interrupted one from its last checkpoint. The table
(OUT/table.md, OUT/table.json) gives mean +- sample std over seeds; a difference within twice
its standard error is a tie, and each comparison says what difference its seeds resolve. See
docs/studies.md."""


def _configure_study(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = _STUDY_EPILOG
    parser.add_argument(
        "name",
        nargs="?",
        default=None,
        metavar="NAME",
        help="the study: " + ", ".join(_STUDY_NAMES) + ", or a study file (FILE.yaml)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="the study folder (default out/study-NAME); an earlier run there is continued",
    )
    parser.add_argument(
        "--seeds",
        default="3",
        metavar="SEEDS",
        help="a count (3, the default: seeds 0,1,2) or the seeds (0,4); train.seed of each run",
    )
    parser.add_argument(
        "--budget",
        type=float,
        default=None,
        metavar="SECONDS",
        help="training seconds per (variant, seed) run (default 240: the whole "
        "generalization study, 3 seeds, in about 80 min on 2 CPU cores)",
    )
    parser.add_argument(
        "--variants",
        default=None,
        metavar="LIST",
        help="only these variants, comma-separated (and the ones they reuse)",
    )
    parser.add_argument(
        "--dataset",
        type=Path,
        default=None,
        metavar="DIR",
        help="a BOP dataset folder (data.root; default: the generated demo dataset)",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="a YAML or JSON run configuration merged over the study's base",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one setting of every run, e.g. --set eval.max_samples=800; "
        "PATTERN:KEY=VALUE only for the variants whose name or model.type matches PATTERN, "
        "e.g. --set 'densefusion*:model.k=8' (repeatable)",
    )
    parser.add_argument(
        "--list",
        action="store_true",
        help="list the studies (or NAME's variants) with the paper's numbers, run nothing",
    )
    parser.add_argument(
        "--verbose", action="store_true", help="also print each run's own training output"
    )


def run_study_command(args: argparse.Namespace) -> int:
    """``prgcn study``: :func:`prgcn_modules.engine.study.run_study`."""
    from .engine.study import STUDIES, describe_studies, get_study, run_study
    from .errors import ConfigError

    if args.list:
        print(describe_studies(None if args.name is None else get_study(args.name)))
        return 0
    if args.name is None:
        raise ConfigError(f"prgcn study needs a NAME: one of {', '.join(STUDIES)}")
    study = get_study(args.name)
    run_study(
        study,
        study_dir=args.out or Path("out") / f"study-{study.name}",
        seeds=args.seeds,
        budget_s=args.budget,
        variants=args.variants,
        dataset=args.dataset,
        overrides=args.overrides,
        config_path=args.config,
        quiet_runs=not args.verbose,
    )
    return 0


SUBCOMMANDS: list[Subcommand] = [
    Subcommand(
        "synth",
        "generate a synthetic BOP dataset (train and test splits)",
        _configure_synth,
        run_synth,
    ),
    Subcommand(
        "render-depth",
        "complete a BOP dataset without depth: rendered depth, masks",
        _configure_render_depth,
        run_render_depth,
    ),
    *(Subcommand(*command) for command in ENGINE_COMMANDS),
    Subcommand(*PLUGINS_COMMAND),
    Subcommand(
        "study",
        "rerun a paper table (generalization, ablation, prn-loss, segmentation): seeds, ties",
        _configure_study,
        run_study_command,
    ),
]
"""Every ``prgcn`` subcommand, in ``prgcn --help`` order (docs/cli.md is generated from them)."""


def build_parser() -> argparse.ArgumentParser:
    """The ``prgcn`` parser with one sub-parser per entry of :data:`SUBCOMMANDS`."""
    parser = argparse.ArgumentParser(
        prog="prgcn", description="PR-GCN modules: data generation, training, evaluation."
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for command in SUBCOMMANDS:
        sub = subparsers.add_parser(command.name, help=command.help, description=command.help)
        command.configure(sub)
        sub.set_defaults(run=command.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``prgcn`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # --help (0) or a usage error (2, message already printed)
        return int(exit_.code) if isinstance(exit_.code, int) else EXIT_USAGE
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return int(args.run(args))
    except PrgcnError as error:
        print(f"prgcn {args.command}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as error:  # the disk failed outside a file write (a folder, a sync)
        from .io import DISK_ERRNOS, WriteError

        if error.errno not in DISK_ERRNOS:
            raise
        print(f"prgcn {args.command}: error: {WriteError(error.filename or '?', error)}",
              file=sys.stderr)  # fmt: skip
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"prgcn {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
