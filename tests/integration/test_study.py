"""``prgcn study`` end to end at a tiny budget: every study writes its table; an interrupted
study resumes without retraining what finished; a reused model is evaluated, not retrained."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit" / "engine"))
from tiny_run import make_dataset  # noqa: E402

from prgcn_modules.engine.study import STUDIES, Study, Variant, run_study  # noqa: E402
from prgcn_modules.errors import ConfigError  # noqa: E402

# Two steps of batch 2 per run, four evaluation samples.
TINY_BASE = {
    "data": {"num_points": 100, "num_model_points": 50, "num_gt_points": 32},
    "train": {
        "epochs": 1,
        "batch_size": 2,
        "prn_batch_size": 2,
        "max_steps_per_epoch": 2,
        "num_threads": 1,
        "progress": False,
        "log_every_steps": 1,
        "device": "cpu",
        "keep_last": 2,
    },
    "eval": {"max_samples": 4, "batch_size": 4, "plots": False, "bop_csv": False},
}
# The interrupted study also checkpoints after every step, so that it resumes mid-epoch (each
# checkpoint of a real PR-GCN is about 0.2 GB to write and check: the other studies do not).
EVERY_STEP_BASE = {**TINY_BASE, "train": {**TINY_BASE["train"], "checkpoint_every_steps": 1}}
# The smallest parts each model's checks allow, scoped by model type (their keys differ).
TINY_MODEL = [
    f"{model_type}:{setting}"
    for model_type in ("prgcn", "dgcnn-baseline", "densefusion*")
    for setting in (
        "model.num_refined=16",
        "model.num_refined_samples=8",
        "model.k=4",
        "model.fused_channels=[16]",
    )
] + [
    "data.n_scene=256",
    "pvn3d*:model.sa_npoints=[64,32,16,8]",
    "pvn3d*:model.k=8",
    "pvn3d*:model.texture_pyramid_channels=16",
    "pvn3d*:model.texture_psp_channels=32",
    "pvn3d*:model.texture_up_channels=[]",
    "pvn3d*:train.batch_size=1",  # a scene step at 320 x 240 is the slowest: one frame, once
    "pvn3d*:train.max_steps_per_epoch=1",
]


class Interrupted(Exception):
    pass


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("study-data") / "tiny")


def _run(name, folder, dataset, base=TINY_BASE, **options):
    lines: list[str] = []
    result = run_study(
        name,
        study_dir=folder,
        dataset=dataset,
        base=base,
        overrides=TINY_MODEL,
        print_fn=lines.append,
        **{"seeds": 1, **options},
    )
    return result, "\n".join(lines)


def _one(value):
    """The table's summary of one seed's value."""
    return {"values": [value], "mean": value, "spread": None}


def _shape(table):
    """The table without its numbers: keys, rows, states, seeds."""
    rows = [
        (row["variant"], row["state"], tuple(row["seeds"]), tuple(sorted(row["metrics"])))
        for row in table["rows"]
    ]
    return sorted(table), rows


# PRN-MR is the default PR-GCN, which the ablation study's last row already trains.
PRN_LOSS = "no-prn,prn-sr"


@pytest.fixture(scope="module")
def prn_loss(dataset, tmp_path_factory):
    folder = tmp_path_factory.mktemp("prn-loss") / "study"
    return _run("prn-loss", folder, dataset, variants=PRN_LOSS)


# Time: of the generalization study, two DenseFusion-style rows (the plain host and both
# modules) and PVN3D w/ MMF-GCN run here (plain PVN3D runs in the segmentation study).
# Of the segmentation study: PR-GCN with GT masks and with the segmenter's (which trains it).
SUBSETS = {
    "generalization": "densefusion,densefusion+both,pvn3d+mmfgcn",
    "segmentation": "prgcn-pvn3d-masks",
}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["generalization", "ablation", "segmentation"])
def test_study_runs_end_to_end(name, dataset, tmp_path):
    result, log = _run(name, tmp_path / "study", dataset, variants=SUBSETS.get(name))
    table = json.loads((tmp_path / "study" / "table.json").read_text())
    assert table == result.table
    assert table["study"] == name and table["seeds"] == [0]
    study = STUDIES[name]
    wanted = {
        "generalization": ["densefusion", "densefusion+both", "pvn3d+mmfgcn"],
        "ablation": ["dgcnn-baseline", "baseline+prn", "baseline+mmfgcn", "prgcn"],
        "segmentation": ["prgcn-gt-masks", "pvn3d-segmenter", "prgcn-pvn3d-masks"],
    }[name]
    assert [row["variant"] for row in table["rows"]] == wanted
    ran = [row for row in table["rows"] if row["state"] == "run"]
    assert len(ran) == len(wanted), [row["state"] for row in table["rows"]]
    for row in ran:
        run_dir = tmp_path / "study" / row["variant"] / "seed-0"
        assert (run_dir / "model.pt").is_file() or row["reuses"]
        assert (run_dir / "study-result.json").is_file()
        assert (run_dir / "eval" / "report.json").is_file()
        for metric in study.metrics:
            assert 0.0 <= row["metrics"][metric]["mean"] <= 100.0
        assert row["verdict"] in ("not ranked", "did not learn", "reference") or row["delta"]
        assert f"  {row['variant']}" in log
        record = json.loads((run_dir / "study-result.json").read_text())
        assert row["found_rate"] == (
            None if record["found_rate"] is None else _one(record["found_rate"])
        )
        # scene models and segmenter masks find objects (or not); ground-truth crops do not
        finds = row["model_type"].startswith("pvn3d") or "masks" in row["eval"]
        assert (record["found_rate"] is not None) == finds, row["variant"]
        if finds:
            assert 0.0 <= record["found_rate"] <= 100.0
    if name == "segmentation":  # the same PR-GCN, evaluated on the segmenter's masks
        masks = {row["variant"]: row for row in ran}["prgcn-pvn3d-masks"]
        segmenter = tmp_path / "study" / "pvn3d-segmenter" / "seed-0"
        assert masks["eval"] == {"masks": "segmenter:{run:pvn3d-segmenter}"}
        assert masks["reuses"] == "prgcn-gt-masks" and masks["reference"] == "prgcn-gt-masks"
        run_dir = tmp_path / "study" / "prgcn-pvn3d-masks" / "seed-0"
        assert not (run_dir / "model.pt").exists()
        assert f"segmenter:{segmenter}" in (run_dir / "config.yaml").read_text()
    markdown = (tmp_path / "study" / "table.md").read_text()
    assert markdown.startswith(f"# prgcn study {name}: ")
    assert study.paper_label in markdown and study.paper_table in markdown
    assert ("found / mask IoU" in markdown) == (name != "ablation")
    # two steps learn nothing: the table says so instead of ranking
    assert table["learnt"] is False and "not ranked" in markdown


@pytest.mark.slow
def test_prn_loss_study_and_a_rerun_keeps_everything(prn_loss, dataset):
    result, _log = prn_loss
    assert [row["variant"] for row in result.table["rows"]] == ["no-prn", "prn-sr"]
    assert result.trained == [("no-prn", 0), ("prn-sr", 0)]
    folder = result.json.parent
    stamps = {p: p.stat().st_mtime_ns for p in folder.glob("*/seed-0/model.pt")}
    again, log = _run("prn-loss", folder, dataset, variants=PRN_LOSS)
    assert again.trained == []
    assert log.count("done (kept)") == 2
    assert {p: p.stat().st_mtime_ns for p in folder.glob("*/seed-0/model.pt")} == stamps
    assert again.table["rows"] == result.table["rows"]
    with pytest.raises(ConfigError, match="made with another configuration"):
        _run("prn-loss", folder, dataset, variants=PRN_LOSS, budget_s=5.0)


@pytest.mark.slow
def test_interrupted_study_resumes_where_it_stopped(prn_loss, dataset, tmp_path):
    folder = tmp_path / "study"
    steps: list[tuple[str, int]] = []

    interrupted: list[bool] = []

    def interrupt(variant, seed, info):
        steps.append((variant, info.global_step))
        if variant == "prn-sr" and info.global_step == 2 and not interrupted:
            interrupted.append(True)
            raise Interrupted

    def run():
        return _run(
            "prn-loss", folder, dataset, EVERY_STEP_BASE, variants=PRN_LOSS, on_step_end=interrupt
        )

    with pytest.raises(Interrupted):
        run()
    assert (folder / "no-prn" / "seed-0" / "study-result.json").is_file()
    assert not (folder / "prn-sr" / "seed-0" / "study-result.json").exists()
    finished = (folder / "no-prn" / "seed-0" / "model.pt").stat().st_mtime_ns
    steps.clear()
    result, log = run()
    assert "interrupted (resumes)" in log and "resuming" in log
    assert result.trained == [("prn-sr", 0)]  # no-prn is not retrained
    assert (folder / "no-prn" / "seed-0" / "model.pt").stat().st_mtime_ns == finished
    # prn-sr continued after its step-1 checkpoint: its first step now is step 2
    assert [s for v, s in steps if v == "prn-sr"] == [2]
    record = json.loads((folder / "prn-sr" / "seed-0" / "study-result.json").read_text())
    assert record["resumed_from"] and record["steps"] == 2
    assert _shape(result.table) == _shape(prn_loss[0].table)


@pytest.mark.slow
def test_reused_model_is_evaluated_not_trained(dataset, tmp_path):
    study = Study(
        "reuse",
        "one model, two evaluations",
        "Table 0",
        ("add_or_adds_accuracy",),
        (
            Variant("trained", "trained", {"type": "prgcn", "use_prn": False}),
            Variant(
                "looser",
                "the same model, 0.5 d",
                reuse="trained",
                eval={"threshold_fraction": 0.5},
            ),
        ),
        "trained",
    )
    result, _log = _run(study, tmp_path / "study", dataset)
    assert result.trained == [("trained", 0)]
    rows = {row["variant"]: row for row in result.table["rows"]}
    assert rows["looser"]["model_type"] == "prgcn" and rows["looser"]["reuses"] == "trained"
    assert not (tmp_path / "study" / "looser" / "seed-0" / "model.pt").exists()
    strict = rows["trained"]["metrics"]["add_or_adds_accuracy"]["mean"]
    loose = rows["looser"]["metrics"]["add_or_adds_accuracy"]["mean"]
    assert loose >= strict
    report_file = tmp_path / "study" / "looser" / "seed-0" / "eval" / "report.json"
    report = json.loads(report_file.read_text())
    assert report["settings"]["fraction"] == 0.5
