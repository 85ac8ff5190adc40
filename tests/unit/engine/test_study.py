"""engine.study without training: seeds, variants, the paper's tables, spread, verdicts and
what the seeds resolve, learning, the table."""

from __future__ import annotations

import dataclasses
import json
import math
import statistics

import pytest

from prgcn_modules.cli import _STUDY_NAMES, build_parser, main
from prgcn_modules.engine.study import (
    LEARN_MARGIN,
    LEARN_METRIC,
    PAPER_LABEL,
    PRIMARY_METRIC,
    STUDIES,
    RunRecord,
    Study,
    Variant,
    build_table,
    compare_to_reference,
    describe_studies,
    format_table_markdown,
    get_study,
    has_learnt,
    parse_seeds,
    resolution,
    scoped_overrides,
    seeds_needed,
    select_variants,
    spread_of,
    standard_error,
)
from prgcn_modules.errors import ConfigError

# --- seeds and variants -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "seeds"),
    [("3", (0, 1, 2)), (1, (0,)), ("0,1,2", (0, 1, 2)), ("4, 7", (4, 7)), ("5,", (5,))],
)
def test_parse_seeds(text, seeds):
    assert parse_seeds(text) == seeds


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("0", "count of seeds must be >= 1"),
        (0, "count of seeds must be >= 1"),
        ("", "at least one seed"),
        ("a,b", "comma-separated list"),
        ("1,1", "distinct integers >= 0"),
        ("-1,2", "distinct integers >= 0"),
    ],
)
def test_parse_seeds_refuses(text, match):
    with pytest.raises(ConfigError, match=match):
        parse_seeds(text)


def test_get_study_unknown_names_the_studies():
    with pytest.raises(ConfigError, match=r"unknown study 'generalisation' \(did you mean "):
        get_study("generalisation")
    assert get_study("ablation") is STUDIES["ablation"]


def test_select_variants_keeps_order_and_adds_what_is_reused():
    study = STUDIES["segmentation"]
    names = [v.name for v in select_variants(study, "prgcn-pvn3d-masks")]
    assert names == ["prgcn-gt-masks", "pvn3d-segmenter", "prgcn-pvn3d-masks"]
    names = [v.name for v in select_variants(STUDIES["prn-loss"], "prn-mr,no-prn")]
    assert names == ["no-prn", "prn-mr"]
    assert select_variants(study, None) == study.variants


def test_select_variants_unknown_names_the_variants():
    with pytest.raises(ConfigError, match=r"no variant 'prn-xx'; its variants: no-prn, prn-sr"):
        select_variants(STUDIES["prn-loss"], "prn-xx")
    with pytest.raises(ConfigError, match="names no variant"):
        select_variants(STUDIES["prn-loss"], " , ")


def test_study_definition_checks():
    a = Variant("a", "A", {"type": "prgcn"})
    with pytest.raises(ConfigError, match="must be an earlier variant"):
        Study("s", "t", "T", ("adds_auc",), (Variant("b", "B", reuse="a"), a), "a")
    with pytest.raises(ConfigError, match="duplicate variant names"):
        Study("s", "t", "T", ("adds_auc",), (a, a), "a")
    with pytest.raises(ConfigError, match="unknown metric 'auc'"):
        Study("s", "t", "T", ("auc",), (a,), "a")
    with pytest.raises(ConfigError, match="names a folder"):
        Study("s", "t", "T", ("adds_auc",), (Variant("a b", "A"),), "a b")
    with pytest.raises(ConfigError, match="reference 'z' not in"):
        Study("s", "t", "T", ("adds_auc",), (a,), "z")
    with pytest.raises(ConfigError, match="unknown metric 'auc'"):
        Study("s", "t", "T", ("adds_auc",), (a,), "a", primary_metric="auc")
    with pytest.raises(ConfigError, match="paper_metrics names no metric"):
        Study("s", "t", "T", (), (a,), "a")
    with pytest.raises(ConfigError, match=r"paper values for \['adds_below'\], which are not"):
        Study("s", "t", "T", ("adds_auc",), (Variant("a", "A", paper={"adds_below": 1.0}),), "a")


def test_study_metrics_are_the_ranking_metric_then_the_papers():
    a = Variant("a", "A", {"type": "prgcn"})
    study = Study("s", "t", "T", ("adds_auc", "adds_below"), (a,), "a", paper_dataset="Linemod")
    assert PRIMARY_METRIC == "add_or_adds_auc"
    assert study.primary_metric == "add_or_adds_auc"
    assert study.metrics == ("add_or_adds_auc", "adds_auc", "adds_below")
    assert study.paper_label == "paper (Linemod, different data and budget)"
    assert PAPER_LABEL.format(dataset="Linemod") == study.paper_label
    # the ranking metric is not repeated when the paper reports it too
    same = Study("s", "t", "T", ("add_or_adds_auc",), (a,), "a")
    assert same.metrics == ("add_or_adds_auc",)


def test_the_studies_are_the_papers_tables():
    generalization = STUDIES["generalization"]
    assert [v.model["type"] for v in generalization.variants] == [
        "densefusion",
        "densefusion+prn",
        "densefusion+mmfgcn",
        "densefusion+both",
        "pvn3d",
        "pvn3d+mmfgcn",
    ]
    # PVN3D rows are compared with PVN3D, not with DenseFusion
    assert generalization.reference_of(generalization.variant("pvn3d+mmfgcn")) == "pvn3d"
    prn_loss = {v.name: v.model for v in STUDIES["prn-loss"].variants}
    assert prn_loss["no-prn"]["use_prn"] is False
    assert prn_loss["prn-sr"]["single_resolution"] is True
    assert "single_resolution" not in prn_loss["prn-mr"]
    ablation = {v.name: v.model for v in STUDIES["ablation"].variants}
    assert ablation["dgcnn-baseline"]["type"] == "dgcnn-baseline"
    assert ablation["baseline+prn"]["use_prn"] is True
    assert ablation["baseline+mmfgcn"] == {**ablation["prgcn"], "use_prn": False}


# The paper's tables (Zhou et al., ICCV 2021), copied by hand: numbered by the order of the
# captions, each on the paper's own metrics and dataset.
PAPER = {
    "generalization": (
        "Table 6 (YCB-Video)",
        "YCB-Video",
        ("adds_auc", "adds_below"),
        {
            "densefusion": (93.1, 96.8),
            "densefusion+prn": (94.1, 97.2),
            "densefusion+mmfgcn": (93.5, 97.2),
            "densefusion+both": (94.9, 98.1),
            "pvn3d": (95.5, 97.6),
            "pvn3d+mmfgcn": (96.2, 98.4),
        },
    ),
    "ablation": (
        "Table 5 (Linemod)",
        "Linemod",
        ("add_or_adds_accuracy",),
        {
            "dgcnn-baseline": (94.8,),
            "baseline+prn": (96.8,),
            "baseline+mmfgcn": (96.9,),
            "prgcn": (98.9,),
        },
    ),
    "segmentation": (
        "Table 7 (YCB-Video)",
        "YCB-Video",
        ("adds_auc", "adds_below"),
        {
            "prgcn-gt-masks": (96.9, 99.9),
            "densefusion-gt-masks": (94.5, 98.1),
            "pvn3d-segmenter": (95.5, 97.6),
            "prgcn-pvn3d-masks": (95.8, 98.5),
            "densefusion-pvn3d-masks": (91.8, 92.8),
        },
    ),
    "prn-loss": (
        "Table 8 (YCB-Video)",
        "YCB-Video",
        ("adds_auc", "adds_below"),
        {"no-prn": (94.0, 97.1), "prn-sr": (94.6, 96.6), "prn-mr": (95.8, 98.5)},
    ),
}


@pytest.mark.parametrize("name", sorted(PAPER))
def test_paper_values_are_the_papers(name):
    table, dataset, metrics, values = PAPER[name]
    study = STUDIES[name]
    assert study.paper_table == table and study.paper_dataset == dataset
    assert study.paper_metrics == metrics
    assert study.metrics == ("add_or_adds_auc", *metrics)  # ranked on ADD(-S) AUC
    assert dataset in study.paper_label
    # every row, every cell: the paper reports all of them for these studies
    assert [v.name for v in study.variants] == list(values)
    for variant in study.variants:
        assert dict(variant.paper) == dict(zip(metrics, values[variant.name], strict=True))
    # and the table carries them, none left as "—"
    table_data = build_table(
        study, study.variants, {}, {}, seeds=[0], budget_s=None, dataset="d", machine="m"
    )
    for row in table_data["rows"]:
        assert all(row["paper"][m] is not None for m in metrics), row["variant"]
    lines = [line for line in format_table_markdown(table_data).splitlines() if line[:2] == "| "]
    assert lines[0].endswith(" | ".join(f"paper {table_data['metric_titles'][m]}" for m in metrics)
                             + " |")  # fmt: skip
    for line, variant in zip(lines[1:], study.variants, strict=True):
        cells = [cell.strip() for cell in line.strip("|").split("|")]
        assert cells[-len(metrics) :] == [f"{v:.1f}" for v in values[variant.name]]


def test_tables_are_numbered_as_in_the_paper():
    numbers = {name: study.paper_table.split(" (")[0] for name, study in STUDIES.items()}
    assert numbers == {
        "generalization": "Table 6",
        "ablation": "Table 5",
        "prn-loss": "Table 8",
        "segmentation": "Table 7",
    }


# --- spread, ties, learning ---------------------------------------------------------------------


def test_spread_is_the_sample_std():
    assert spread_of([1.0, 3.0]) == pytest.approx(2**0.5)
    assert spread_of([2.0, 4.0, 9.0]) == pytest.approx(statistics.stdev([2.0, 4.0, 9.0]))
    assert spread_of([5.0]) is None


def test_standard_error_of_the_difference_of_means():
    # s = 1 on both sides, n = 3: se = sqrt(1/3 + 1/3)
    assert standard_error([60.0, 61.0, 62.0], [55.0, 56.0, 57.0]) == pytest.approx(math.sqrt(2 / 3))
    # unequal seeds: s_a² = 2 (n 2), s_b² = 5/3 (n 4): se = sqrt(2/2 + (5/3)/4) = sqrt(17/12)
    assert standard_error([60.0, 62.0], [50.0, 51.0, 52.0, 53.0]) == pytest.approx(
        math.sqrt(17 / 12)
    )
    assert standard_error([60.0], [55.0, 56.0]) is None
    assert standard_error([60.0, 61.0], [55.0]) is None


def test_verdict_is_better_or_worse_beyond_two_standard_errors():
    # 2 se = 2 sqrt(2/3) = 1.633; difference 5 -> better, -5 -> worse
    assert 2 * math.sqrt(2 / 3) == pytest.approx(1.633, abs=1e-3)
    assert compare_to_reference([60.0, 61.0, 62.0], [55.0, 56.0, 57.0]) == (
        pytest.approx(5.0),
        "better",
    )
    assert compare_to_reference([55.0, 56.0, 57.0], [60.0, 61.0, 62.0]) == (
        pytest.approx(-5.0),
        "worse",
    )
    # difference 1 < 1.633 -> tie
    assert compare_to_reference([60.0, 61.0, 62.0], [59.0, 60.0, 61.0]) == (
        pytest.approx(1.0),
        "tie",
    )
    # difference 2: within the two spreads added (1 + 1: the old rule's tie), beyond 2 se
    assert compare_to_reference([60.0, 61.0, 62.0], [58.0, 59.0, 60.0])[1] == "better"
    # unequal seeds: difference 9.5 > 2 sqrt(17/12) = 2.38 -> better
    delta, verdict = compare_to_reference([60.0, 62.0], [50.0, 51.0, 52.0, 53.0])
    assert delta == pytest.approx(9.5) and verdict == "better"
    # no spread on either side: any difference decides, none is a tie
    assert compare_to_reference([52.0, 52.0], [50.0, 50.0]) == (pytest.approx(2.0), "better")
    assert compare_to_reference([50.0, 50.0], [50.0, 50.0])[1] == "tie"


def test_more_seeds_sharpen_the_verdict():
    # 2 seeds each, s = sqrt(2): 2 se = 2 sqrt(2/2 + 2/2) = 2.83 > difference 2 -> tie
    assert compare_to_reference([59.0, 61.0], [57.0, 59.0]) == (pytest.approx(2.0), "tie")
    # the same values four times over (8 seeds, s² = 8/7): 2 se = 2 sqrt(2/7) = 1.07 -> better
    assert standard_error([59.0, 61.0] * 4, [57.0, 59.0] * 4) == pytest.approx(math.sqrt(2 / 7))
    assert compare_to_reference([59.0, 61.0] * 4, [57.0, 59.0] * 4)[1] == "better"


def test_one_seed_gives_no_verdict():
    assert compare_to_reference([90.0], [10.0]) == (pytest.approx(80.0), "no verdict (1 seed)")
    assert compare_to_reference([90.0, 91.0], [10.0]) == (
        pytest.approx(80.5),
        "no verdict (1 seed)",
    )
    assert resolution([90.0], [10.0, 11.0]) is None


def test_seeds_needed_for_a_difference():
    # n >= 4 (s_a² + s_b²) / δ², rounded up
    assert seeds_needed(1.0, 1.0, 1.0) == 8  # 4 * 2 / 1
    assert seeds_needed(2.0, 1.0, 1.0) == 20  # 4 * 5 / 1
    assert seeds_needed(2.0, 1.0, 2.0) == 5  # 4 * 5 / 4
    assert seeds_needed(1.5, 2.5, 1.0) == 34  # 4 * 8.5 / 1
    assert seeds_needed(1.5, 2.5, 2.0) == 9  # 4 * 8.5 / 4 = 8.5 -> 9
    assert seeds_needed(1.5, 2.5, 3.0) == 4  # 34 / 9 = 3.78 -> 4
    assert seeds_needed(0.1, 0.2, 0.1) == 20  # 20.000000000000004 in floating point: 20
    assert seeds_needed(0.0, 0.0, 1.0) == 2  # no spread: the fewest seeds with a verdict
    with pytest.raises(ValueError, match="difference must be > 0"):
        seeds_needed(1.0, 1.0, 0.0)


def test_resolution_of_a_comparison():
    spread = resolution([60.0, 61.0, 62.0], [55.0, 56.0, 57.0])
    assert spread["seeds"] == [3, 3]
    assert spread["standard_error"] == pytest.approx(math.sqrt(2 / 3))
    assert spread["resolvable"] == pytest.approx(1.633, abs=1e-3)
    assert spread["seeds_needed"] == {"1": 8, "2": 2}
    # s_a² = 4, s_b² = 3.24, 3 seeds: 2 se = 2 sqrt(7.24 / 3) = 3.107; 1 point: 28.96 -> 29,
    # 2 points: 7.24 -> 8
    spread = resolution([50.0, 52.0, 54.0], [40.0, 41.8, 43.6])
    assert spread["resolvable"] == pytest.approx(2 * math.sqrt(7.24 / 3))
    assert spread["seeds_needed"] == {"1": 29, "2": 8}


def test_has_learnt_needs_the_margin_and_the_spread():
    assert has_learnt([20.0, 22.0], [10.0, 10.0])
    assert not has_learnt([14.0, 15.0], [10.0, 10.0])  # 4.5 points < LEARN_MARGIN
    assert not has_learnt([10.0, 40.0], [10.0, 10.0])  # 15 points < spread 21.2
    assert LEARN_MARGIN == 5.0


# --- the table ------------------------------------------------------------------------------------

TOY = Study(
    "toy",
    "a toy table",
    "Table 0 (Toyset)",
    ("adds_auc", "adds_below"),
    (
        Variant("ref", "Reference", {"type": "prgcn"}, {"adds_auc": 90.0, "adds_below": 95.0}),
        Variant("good", "Good", {"type": "prgcn"}, {"adds_auc": 91.0, "adds_below": 96.0}),
        Variant("bad", "Bad", {"type": "prgcn"}, {"adds_auc": 92.0}),
        Variant("same", "Same", {"type": "prgcn"}, {"adds_auc": 89.0}),
        Variant("flat", "Flat", {"type": "prgcn"}),
        Variant("absent", "Absent", {"type": "nope"}),
    ),
    "ref",
    paper_dataset="Toyset",
)


def _record(
    name: str,
    seed: int,
    auc: float,
    acc: float,
    base_acc: float = 10.0,
    found: float | None = None,
    iou: float | None = None,
) -> RunRecord:
    """``auc``: ADD(-S) AUC (the primary metric); ADD-S AUC and ADD-S < 2 cm are 20 and 10
    points above it; ``acc``: ADD(-S) < 0.1 d."""
    metrics = {
        PRIMARY_METRIC: auc,
        "adds_auc": auc + 20.0,
        "adds_below": auc + 10.0,
        LEARN_METRIC: acc,
    }
    return RunRecord(
        variant=name,
        seed=seed,
        metrics=metrics,
        baseline={PRIMARY_METRIC: 30.0, "adds_auc": 95.0, LEARN_METRIC: base_acc},
        pooled=dict(metrics),
        samples=10,
        steps=3,
        train_seconds=1.0,
        seconds=2.0,
        ended_by="epochs",
        resumed_from=None,
        fingerprint="x",
        found_rate=found,
        mask_iou=iou,
    )


def _runs(name, aucs, accs, **options):
    return [
        _record(name, s, auc, acc, **options)
        for s, (auc, acc) in enumerate(zip(aucs, accs, strict=True))
    ]


def _table(records, skipped=None, seeds=(0, 1, 2)):
    return build_table(
        TOY,
        TOY.variants,
        records,
        skipped if skipped is not None else {"absent": "not run: model type 'nope' not registered"},
        seeds=list(seeds),
        budget_s=60.0,
        dataset="toy data",
        machine="toy machine",
    )


def _rows(table):
    return {row["variant"]: row for row in table["rows"]}


def _toy_records():
    return {
        "ref": _runs("ref", [60.0, 61.0, 62.0], [40.0, 41.0, 42.0]),
        "good": _runs("good", [65.0, 66.0, 67.0], [50.0, 51.0, 52.0]),
        "bad": _runs("bad", [55.0, 56.0, 57.0], [30.0, 31.0, 32.0]),
        "same": _runs("same", [60.0, 62.0, 64.0], [41.0, 42.0, 43.0]),
        "flat": _runs("flat", [80.0, 80.0, 80.0], [11.0, 12.0, 11.0]),
        "absent": [],
    }


def test_table_ranks_learnt_variants_and_flags_the_others():
    table = _table(_toy_records())
    rows = _rows(table)
    assert table["version"] == 2 and table["learnt"] is True and table["note"] == ""
    assert table["metrics"] == [PRIMARY_METRIC, "adds_auc", "adds_below"]
    assert table["primary_metric"] == PRIMARY_METRIC
    assert table["paper_metrics"] == ["adds_auc", "adds_below"]
    assert table["paper_label"] == "paper (Toyset, different data and budget)"
    assert "2 se" in table["verdict_rule"] and "sqrt(s_a²/n_a + s_b²/n_b)" in table["verdict_rule"]
    assert rows["ref"]["verdict"] == "reference" and rows["ref"]["resolution"] is None
    assert rows["good"]["verdict"] == "better"
    assert rows["good"]["delta"] == pytest.approx(5.0)
    assert rows["good"]["metrics"][PRIMARY_METRIC]["mean"] == pytest.approx(66.0)
    assert rows["good"]["metrics"]["adds_auc"]["mean"] == pytest.approx(86.0)
    assert rows["good"]["metrics"][PRIMARY_METRIC]["spread"] == pytest.approx(1.0)
    assert rows["good"]["paper"] == {"adds_auc": 91.0, "adds_below": 96.0}
    assert rows["good"]["paper_delta"] == pytest.approx(1.0)
    assert rows["good"]["paper_direction_agrees"] is True
    assert rows["bad"]["verdict"] == "worse" and rows["bad"]["paper_direction_agrees"] is False
    assert rows["bad"]["paper"] == {"adds_auc": 92.0, "adds_below": None}
    # difference 1, 2 se = 2 sqrt(4/3 + 1/3) = 2.58: a tie, which has no direction
    assert rows["same"]["verdict"] == "tie" and rows["same"]["paper_direction_agrees"] is None
    assert rows["same"]["resolution"]["resolvable"] == pytest.approx(2 * math.sqrt(5 / 3))
    assert rows["same"]["resolution"]["seeds_needed"] == {"1": 20, "2": 5}
    # a high ADD(-S) AUC does not count as learning: ADD(-S) < 0.1 d is at the baseline
    assert rows["flat"]["verdict"] == "did not learn" and rows["flat"]["learnt"] is False
    assert rows["flat"]["resolution"] is None
    assert rows["absent"]["state"] == "not run: model type 'nope' not registered"
    assert rows["absent"]["metrics"] == {} and rows["absent"]["found_rate"] is None
    assert json.loads(json.dumps(table)) == table  # table.json holds it as it is
    text = format_table_markdown(table)
    head = (
        "| variant | model.type | ours ADD(-S) AUC | ours ADD-S AUC | ours ADD-S < 2 cm "
        "| Δ ADD(-S) AUC vs reference | verdict | ours / baseline ADD(-S) "
        "| paper ADD-S AUC | paper ADD-S < 2 cm |"
    )
    assert head in text
    assert (
        "| Good | prgcn | 66.0 ± 1.0 | 86.0 ± 1.0 | 76.0 ± 1.0 | +5.0 | better (vs ref) "
        "| 51.0 / 10.0 | 91.0 | 96.0 |"
    ) in text
    assert "| Bad | prgcn | 56.0 ± 1.0 | 76.0 ± 1.0 | 66.0 ± 1.0 | -5.0 | worse (vs ref) " in text
    assert "| 31.0 / 10.0 | 92.0 | — |" in text
    assert "| Absent | nope | not run: model type 'nope' not registered |" in text
    reference = (
        "| Reference | prgcn | 61.0 ± 1.0 | 81.0 ± 1.0 | 71.0 ± 1.0 |  | reference "
        "| 41.0 / 10.0 | 90.0 | 95.0 |"
    )
    assert reference in text
    assert "found / mask IoU" not in text  # no row measured them: no column
    assert "paper (Toyset, different data and budget)" in text
    assert "seeds: 0, 1, 2" in text and "toy machine" in text
    assert "- dataset: toy data" in text
    assert "training budget per run: 1 min 00 s" in text
    assert "> 2 se, se = sqrt(s_a²/n_a + s_b²/n_b)" in text


def test_table_states_what_the_seeds_resolve():
    table = _table(_toy_records())
    assert table["resolution_notes"] == [
        "good vs ref: resolves ≥ 1.6 points ADD(-S) AUC with 3 seeds, not enough for a "
        "difference of the paper's size (+1.0 ADD-S AUC); 1 point needs 8 seeds per row, "
        "2 points need 2",
        "bad vs ref: resolves ≥ 1.6 points ADD(-S) AUC with 3 seeds, enough for a difference "
        "of the paper's size (+2.0 ADD-S AUC); 1 point needs 8 seeds per row, 2 points need 2",
        "same vs ref: resolves ≥ 2.6 points ADD(-S) AUC with 3 seeds, not enough for a "
        "difference of the paper's size (-1.0 ADD-S AUC); 1 point needs 20 seeds per row, "
        "2 points need 5",
    ]
    text = format_table_markdown(table)
    for note in table["resolution_notes"]:
        assert f"\n- {note}\n" in text


def test_table_says_where_the_direction_differs_from_the_papers():
    table = _table(_toy_records())
    assert table["direction_notes"] == [
        "Direction differs from the paper: Bad is worse than Reference here (-5.0 ADD(-S) "
        "AUC), better in the paper (+2.0 ADD-S AUC)."
    ]
    assert "\nDirection differs from the paper: Bad is worse" in format_table_markdown(table)
    # without the row against the paper, the agreement is said instead
    records = _toy_records()
    del records["bad"]
    table = _table(records)
    assert table["direction_notes"] == ["Every better / worse verdict has the paper's direction."]


def test_table_summary_sentence():
    table = _table(_toy_records())
    summary = (
        "Good beats Reference by 5.0 points ADD(-S) AUC; Bad trails Reference by 5.0 points "
        "ADD(-S) AUC; Same ties with Reference; Flat did not learn; Absent not run."
    )
    assert table["summary"] == summary
    assert format_table_markdown(table).endswith("\n\n" + summary + "\n")
    # one seed: no verdict, and the summary says so
    records = {name: runs[:1] for name, runs in _toy_records().items()}
    table = _table(records, skipped={}, seeds=[0])
    assert _rows(table)["good"]["verdict"] == "no verdict (1 seed)"
    assert table["resolution_notes"] == [] and table["direction_notes"] == []
    assert table["summary"] == (
        "Good, Bad and Same: no verdict with one seed; Flat did not learn; Absent not run."
    )


def test_table_says_when_nothing_learnt():
    records = {
        name: _runs(name, [70.0 + i, 71.0 + i], [12.0, 13.0])
        for i, name in enumerate(["ref", "good", "same", "flat"])
    }
    table = _table(records, skipped={}, seeds=[0, 1])
    assert table["learnt"] is False
    assert {row["verdict"] for row in table["rows"] if row["state"] == "run"} == {"not ranked"}
    assert "no variant learnt beyond the trivial baseline" in table["note"]
    assert table["summary"] == table["note"]
    assert table["resolution_notes"] == [] and table["direction_notes"] == []
    text = format_table_markdown(table)
    assert "are not ranked" in text and text.endswith(f"**{table['note']}.**\n")


def test_reference_that_did_not_learn_ranks_nobody():
    records = {
        "ref": _runs("ref", [60.0, 62.0], [11.0, 11.0]),
        "good": _runs("good", [70.0, 72.0], [50.0, 52.0]),
    }
    table = _table(records, skipped={}, seeds=[0, 1])
    rows = _rows(table)
    assert rows["ref"]["verdict"] == "did not learn"
    assert rows["good"]["verdict"].startswith("not ranked (reference did not learn")
    assert rows["same"]["state"] == "not run"
    assert "Good not ranked (reference did not learn or was not run)" in table["summary"]


# --- scene models: found rate and mask IoU ------------------------------------------------------


def test_found_rate_and_mask_iou_are_shown_where_measured():
    records = _toy_records()
    records["good"] = [
        _record("good", 0, 65.0, 50.0, found=75.0, iou=60.0),
        _record("good", 1, 66.0, 51.0, found=85.0, iou=70.0),
        _record("good", 2, 67.0, 52.0, found=80.0, iou=None),
    ]
    records["bad"] = _runs("bad", [55.0, 56.0, 57.0], [30.0, 31.0, 32.0], found=90.0)
    table = _table(records)
    rows = _rows(table)
    assert rows["good"]["found_rate"]["mean"] == pytest.approx(80.0)
    assert rows["good"]["found_rate"]["spread"] == pytest.approx(5.0)
    assert rows["good"]["mask_iou"]["values"] == [60.0, 70.0]  # the seeds that measured it
    assert rows["bad"]["found_rate"]["spread"] == pytest.approx(0.0)
    assert rows["bad"]["mask_iou"] is None and rows["ref"]["found_rate"] is None
    text = format_table_markdown(table)
    assert "| ours / baseline ADD(-S) | found / mask IoU | paper ADD-S AUC |" in text
    assert "| better (vs ref) | 51.0 / 10.0 | 80.0 ± 5.0 / 65.0 ± 7.1 | 91.0 | 96.0 |" in text
    assert "| worse (vs ref) | 31.0 / 10.0 | 90.0 ± 0.0 / — | 92.0 | — |" in text
    assert "| reference | 41.0 / 10.0 | — | 90.0 | 95.0 |" in text
    # a row that did not run keeps the columns aligned
    lines = text.splitlines()
    absent = next(line for line in lines if line.startswith("| Absent"))
    header = next(line for line in lines if line.startswith("| variant"))
    assert absent.count("|") == header.count("|")
    assert absent.endswith("| — | — |")  # its paper cells, in their columns


def test_run_record_reads_old_files_and_the_new_fields(tmp_path):
    record = _record("pvn3d", 0, 50.0, 20.0, found=87.5, iou=61.0)
    path = tmp_path / "study-result.json"
    path.write_text(json.dumps(dataclasses.asdict(record)))
    assert RunRecord.read(path) == record
    old = dataclasses.asdict(record)
    del old["found_rate"], old["mask_iou"]  # a file of the version before these fields
    path.write_text(json.dumps(old))
    loaded = RunRecord.read(path)
    assert loaded.found_rate is None and loaded.mask_iou is None
    assert loaded.metrics == record.metrics and loaded.fingerprint == "x"
    del old["fingerprint"]  # a required field stays required
    path.write_text(json.dumps(old))
    with pytest.raises(KeyError):
        RunRecord.read(path)


def test_found_rate_of_an_evaluation(tmp_path):
    from types import SimpleNamespace

    from prgcn_modules.engine.study_run import _finding, _run_config

    study = STUDIES["segmentation"]

    def config(name):
        variant = study.variant(name)
        return _run_config(
            study, variant, 0, tmp_path / name, study_dir=tmp_path, base={}, overrides=[]
        )

    evaluation = SimpleNamespace(records=[object()] * 8, missed=2, mask_iou=0.625)
    # a scene model: 6 of 8 instances found, the mask IoU in percent
    assert _finding(config("pvn3d-segmenter"), evaluation) == (75.0, 62.5)
    # before EvaluationResult has mask_iou: the found rate alone
    no_iou = SimpleNamespace(records=[object()] * 8, missed=0)
    assert _finding(config("pvn3d-segmenter"), no_iou) == (100.0, None)
    # an object model on ground-truth masks finds nothing: no found rate
    assert _finding(config("prgcn-gt-masks"), no_iou) == (None, None)
    # ... but on the segmenter's masks it does
    assert _finding(config("prgcn-pvn3d-masks"), evaluation) == (75.0, 62.5)


# --- describe and the command line ----------------------------------------------------------------


def test_describe_lists_variants_and_paper_numbers():
    text = describe_studies(STUDIES["generalization"])
    assert "paper ADD-S AUC  paper ADD-S < 2 cm" in text
    line = next(line for line in text.splitlines() if line.startswith("pvn3d+mmfgcn "))
    assert line.split()[-2:] == ["96.2", "98.4"]
    assert "ranked on ours ADD(-S) AUC; paper (YCB-Video, different data and budget)" in text
    ablation = describe_studies(STUDIES["ablation"])
    assert "paper (Linemod, different data and budget)" in ablation
    line = next(line for line in ablation.splitlines() if line.startswith("prgcn "))
    assert line.split()[-1] == "98.9"
    overview = describe_studies().splitlines()
    assert [line.split()[0] for line in overview] == list(STUDIES)
    # in the order of the paper's tables
    assert overview[0].split()[1:4] == ["Table", "5", "(Linemod):"]
    assert overview[1].split()[1:4] == ["Table", "6", "(YCB-Video):"]


def test_cli_help_names_every_study(capsys):
    assert set(_STUDY_NAMES) == set(STUDIES)
    parser = build_parser()
    sub = parser._subparsers._group_actions[0].choices["study"]
    text = sub.format_help()
    for name in STUDIES:
        assert name in text
    for option in ("--seeds", "--budget", "--variants", "--dataset", "--set", "--out"):
        assert option in text


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["study", "nope"], "unknown study 'nope'"),
        (["study", "ablation", "--seeds", "0"], "count of seeds must be >= 1"),
        (["study", "ablation", "--variants", "zzz"], "no variant 'zzz'"),
        (["study"], "needs a NAME"),
    ],
)
def test_cli_bad_arguments(argv, match, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path / "s")]) == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_cli_list(capsys):
    assert main(["study", "prn-loss", "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("prn-loss: PRN's loss")
    assert [line.split()[0] for line in lines[3:6]] == ["no-prn", "prn-sr", "prn-mr"]


def test_scoped_overrides_reach_only_the_matching_variants():
    sets = ["eval.max_samples=8", "densefusion*:model.k=8", "pvn3d:data.n_scene=512"]
    assert scoped_overrides(sets, variant="densefusion+prn", model_type="densefusion+prn") == [
        "eval.max_samples=8",
        "model.k=8",
    ]
    assert scoped_overrides(sets, variant="pvn3d", model_type="pvn3d") == [
        "eval.max_samples=8",
        "data.n_scene=512",
    ]
    # the pattern also matches the variant's name, not only its model type
    assert scoped_overrides(["no-prn:model.k=2"], variant="no-prn", model_type="prgcn") == [
        "model.k=2"
    ]
    assert scoped_overrides(sets, variant="prn-mr", model_type="prgcn") == ["eval.max_samples=8"]
    with pytest.raises(ConfigError, match="PATTERN:key.sub=value"):
        scoped_overrides([":model.k=2"], variant="a", model_type="prgcn")


def test_variant_settings_come_before_the_command_line(tmp_path):
    from prgcn_modules.engine.study_run import _run_config

    study = STUDIES["generalization"]
    pvn3d = study.variant("pvn3d")
    assert "train.batch_size=4" in pvn3d.settings
    config = _run_config(study, pvn3d, 3, tmp_path / "r", study_dir=tmp_path, base={}, overrides=[])
    assert config.train.batch_size == 4 and config.train.seed == 3
    assert config.output_dir == str(tmp_path / "r") and config.model["type"] == "pvn3d"
    config = _run_config(
        study, pvn3d, 0, tmp_path / "r", study_dir=tmp_path, base={},
        overrides=["pvn3d:train.batch_size=2", "densefusion:train.batch_size=7"],
    )  # fmt: skip
    assert config.train.batch_size == 2
    densefusion = _run_config(
        study, study.variant("densefusion"), 0, tmp_path / "d", study_dir=tmp_path, base={},
        overrides=["pvn3d:train.batch_size=2"],
    )  # fmt: skip
    assert densefusion.train.batch_size == 8  # RunConfig's default: no PVN3D settings
    with pytest.raises(ConfigError, match=r"variant 'densefusion': unknown config key 'trian"):
        _run_config(
            study, study.variant("densefusion"), 0, tmp_path / "d", study_dir=tmp_path,
            base={}, overrides=["trian.epochs=2"],
        )  # fmt: skip


def test_rows_this_version_cannot_run_say_why():
    from prgcn_modules.engine.config import EvalConfig
    from prgcn_modules.engine.study_run import _unavailable

    study = STUDIES["segmentation"]
    why = _unavailable(study, study.variants)
    assert "prgcn-gt-masks" not in why and "pvn3d-segmenter" not in why
    if "masks" in {f.name for f in dataclasses.fields(EvalConfig)}:  # eval.masks has landed
        assert "prgcn-pvn3d-masks" not in why
    else:
        assert why["prgcn-pvn3d-masks"] == (
            "not run: eval.masks not supported by this version of the engine"
        )
    toy = Study(
        "toy", "t", "T", ("adds_auc",),
        (
            Variant("a", "A", {"type": "not-a-model"}),
            Variant("b", "B", reuse="a"),
        ),
        "a",
    )  # fmt: skip
    assert _unavailable(toy, toy.variants) == {
        "a": "not run: model type 'not-a-model' not registered",
        "b": "not run: model type 'not-a-model' not registered",
    }


def test_rows_without_a_baseline_are_ranked_not_called_untrained():
    records = {
        name: [
            dataclasses.replace(_record(name, s, auc, 0.0), baseline={})
            for s, auc in ((0, base), (1, base + 1.0))
        ]
        for name, base in (("ref", 60.0), ("good", 80.0))
    }
    rows = _rows(_table(records, skipped={}, seeds=[0, 1]))
    assert rows["ref"]["learnt"] is None and rows["ref"]["baseline"] is None
    assert rows["ref"]["verdict"] == "reference"
    assert rows["good"]["verdict"] == "better" and rows["good"]["delta"] == pytest.approx(20.0)
