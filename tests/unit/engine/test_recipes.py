"""The recipes as data: the shipped YAML files, ``base:`` inheritance, ``bf16: auto``, and study
files (configs/, prgcn_modules.engine.config_files, engine.study_catalogue.load_study)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from prgcn_modules.cli import main
from prgcn_modules.engine.config import (
    RunConfig,
    config_to_dict,
    cpu_has_native_bf16,
    load_config,
    save_config,
)
from prgcn_modules.engine.config_files import (
    read_config_file,
    resolve_bases,
    shipped_recipe,
    shipped_recipes,
    shipped_recipes_dir,
)
from prgcn_modules.engine.demo import DEMO_CONFIG, QUICK_CONFIG, demo_config
from prgcn_modules.engine.study_catalogue import (
    DEFAULT_BUDGET_S,
    STUDIES,
    STUDY_BASE_CONFIG,
    get_study,
    load_study,
)
from prgcn_modules.errors import ConfigError

REPO = Path(__file__).resolve().parents[3]


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def test_the_shipped_recipes_are_the_repositorys_configs_folder():
    assert shipped_recipes_dir().resolve() == (REPO / "configs").resolve()
    names = shipped_recipes()
    for name in ("demo", "demo-quick", "lmo", "study-runs", "models/densefusion-cpu"):
        assert name in names
    assert {n for n in names if n.startswith("studies/")} == {f"studies/{s}" for s in STUDIES}
    assert shipped_recipe("demo") == shipped_recipe("demo.yaml") == REPO / "configs" / "demo.yaml"
    assert shipped_recipe("nothing-like-it") is None
    assert shipped_recipe("../pyproject.toml") is None  # never outside the folder


@pytest.mark.parametrize(
    "name", ["demo", "demo-quick", "lmo", "study-runs", "models/densefusion-cpu"]
)
def test_every_shipped_run_recipe_loads_as_a_run_config(name):
    config = load_config(name)  # by name: the shipped file, from any working directory
    assert isinstance(config, RunConfig)
    assert isinstance(config.train.bf16, bool)


def test_the_demo_reads_its_yaml_and_quick_starts_from_it():
    demo = read_config_file(REPO / "configs" / "demo.yaml")
    assert demo["train"]["bf16"] == "auto"  # the file says auto ...
    assert DEMO_CONFIG["train"]["bf16"] is cpu_has_native_bf16()  # ... the recipe resolves it
    assert {k: v for k, v in DEMO_CONFIG.items() if k != "train"} == {
        k: v for k, v in demo.items() if k != "train"
    }
    assert DEMO_CONFIG["model"]["k"] == 16 and DEMO_CONFIG["train"]["time_budget_s"] == 450.0
    # demo-quick.yaml: base demo.yaml, then its own keys
    assert QUICK_CONFIG["model"] == DEMO_CONFIG["model"]
    assert QUICK_CONFIG["data"]["synth"]["num_scenes"] == 4
    assert QUICK_CONFIG["data"]["synth"]["seed"] == 0  # kept from the demo
    assert QUICK_CONFIG["train"]["optim"] == {**DEMO_CONFIG["train"]["optim"], "warmup_steps": 4}
    assert QUICK_CONFIG["output_dir"] == "out/demo-quick"
    assert config_to_dict(demo_config(quick=True)) == config_to_dict(load_config("demo-quick"))
    assert config_to_dict(demo_config()) == config_to_dict(load_config("demo"))


def test_a_shipped_recipe_is_read_by_name_and_the_overrides_follow(tmp_path):
    # the file is read and merged first: an unknown --set key then fails, naming it
    with pytest.raises(ConfigError, match="train.nope"):
        load_config("demo", overrides=["train.nope=1"])
    out = tmp_path / "c.yaml"
    save_config(load_config("demo", overrides=[f"output_dir={tmp_path / 'x'}"]), out)
    assert read_config_file(out)["model"] == {**DEMO_CONFIG["model"], "type": "prgcn"}


def test_base_merges_nested_keys_and_is_taken_from_the_files_folder(tmp_path, monkeypatch):
    _write(
        tmp_path / "recipes" / "parent.yaml", "train: {epochs: 3, batch_size: 4}\nmodel: {k: 8}\n"
    )
    child = _write(tmp_path / "recipes" / "child.yaml", "base: parent.yaml\ntrain: {epochs: 5}\n")
    monkeypatch.chdir(tmp_path)  # not the folder of the files: relative to the file, not cwd
    assert read_config_file(child) == {"train": {"epochs": 5, "batch_size": 4}, "model": {"k": 8}}


def test_a_list_of_bases_merges_in_order_and_later_wins(tmp_path):
    _write(tmp_path / "a.yaml", "train: {epochs: 1, batch_size: 2}\n")
    _write(tmp_path / "b.yaml", "train: {epochs: 9}\n")
    top = _write(tmp_path / "top.yaml", "base: [a.yaml, b.yaml]\n")
    assert read_config_file(top) == {"train": {"epochs": 9, "batch_size": 2}}


def test_a_base_inside_a_section_takes_that_section_of_the_file(tmp_path):
    top = _write(tmp_path / "top.yaml", "model: {base: demo, k: 8}\ntrain: {epochs: 2}\n")
    data = read_config_file(top)
    assert data["model"] == {**DEMO_CONFIG["model"], "k": 8}  # demo's model only
    assert data["train"] == {"epochs": 2} and "data" not in data
    assert resolve_bases({"k": 4, "base": "demo"}, here=tmp_path, where=("model",))["k"] == 4


def test_bases_that_name_each_other_are_refused_with_the_chain(tmp_path):
    _write(tmp_path / "a.yaml", "base: b.yaml\n")
    _write(tmp_path / "b.yaml", "base: a.yaml\n")
    with pytest.raises(ConfigError, match=r"name each other: .*a\.yaml -> .*b\.yaml -> .*a\.yaml"):
        read_config_file(tmp_path / "a.yaml")


def test_a_missing_base_names_the_file_the_folder_and_the_shipped_recipes(tmp_path):
    top = _write(tmp_path / "top.yaml", "base: nowhere.yaml\n")
    with pytest.raises(ConfigError) as error:
        read_config_file(top)
    text = str(error.value)
    assert "nowhere.yaml does not exist" in text and str(tmp_path) in text and "demo-quick" in text
    with pytest.raises(ConfigError, match="must be a file path"):
        read_config_file(_write(tmp_path / "bad.yaml", "base: 3\n"))
    with pytest.raises(ConfigError, match="no mapping at model"):
        _write(tmp_path / "flat.yaml", "model: 3\n")
        read_config_file(_write(tmp_path / "use.yaml", "model: {base: flat.yaml}\n"))
    with pytest.raises(ConfigError, match="does not exist .*shipped recipes"):
        read_config_file(tmp_path / "absent.yaml")


def test_bf16_auto_resolves_to_the_cpus_native_support(tmp_path):
    native = cpu_has_native_bf16()
    top = _write(tmp_path / "r.yaml", "train: {bf16: auto}\n")
    assert load_config(top).train.bf16 is native
    assert load_config(None, overrides=["train.bf16=auto"]).train.bf16 is native
    assert load_config(None, overrides=["train.bf16=true"]).train.bf16 is True
    saved = save_config(load_config(top), tmp_path / "saved.yaml")
    assert read_config_file(saved)["train"]["bf16"] is native  # what ran, not "auto"
    with pytest.raises(ConfigError, match="train.bf16"):
        load_config(None, overrides=["train.bf16=sometimes"])


def test_the_study_base_is_study_runs_yaml_over_the_demo():
    assert set(STUDY_BASE_CONFIG) == {"data", "train", "eval"}  # variants set model, output
    assert STUDY_BASE_CONFIG["data"] == DEMO_CONFIG["data"]
    expected = {**DEMO_CONFIG["train"], "time_budget_s": 240.0, "val_samples": 0, "progress": False}
    assert STUDY_BASE_CONFIG["train"] == expected
    assert DEFAULT_BUDGET_S == 240.0
    assert STUDY_BASE_CONFIG["eval"] == {
        "batch_size": 32,
        "max_samples": 320,
        "plots": False,
        "bop_csv": False,
    }


def test_the_study_files_hold_the_variants_models():
    generalization = STUDIES["generalization"]
    densefusion = read_config_file(REPO / "configs" / "models" / "densefusion-cpu.yaml")["model"]
    prn = generalization.variant("densefusion+prn")
    assert dict(prn.model) == {**densefusion, "type": "densefusion+prn"}
    assert generalization.variant("densefusion+both").model["point_colour"] is True
    assert "point_colour" not in generalization.variant("densefusion").model
    pvn3d = generalization.variant("pvn3d")
    assert dict(pvn3d.model) == {"type": "pvn3d"}
    assert pvn3d.settings == ("train.batch_size=4", "eval.max_samples=160", "train.bf16=false")
    ablation = STUDIES["ablation"]
    assert dict(ablation.variant("prgcn").model) == {**DEMO_CONFIG["model"], "type": "prgcn"}
    assert ablation.variant("baseline+prn").model["type"] == "dgcnn-baseline"
    segmentation = STUDIES["segmentation"]
    reused = segmentation.variant("prgcn-pvn3d-masks")
    assert reused.reuse == "prgcn-gt-masks" and reused.model == {}
    assert reused.eval == {"masks": "segmenter:{run:pvn3d-segmenter}"}
    # the paper's order: Tables 5, 6, 7, 8
    assert [s.paper_table.split(" (")[0] for s in STUDIES.values()] == [
        "Table 5",
        "Table 6",
        "Table 7",
        "Table 8",
    ]


_MY_STUDY = """\
name: my-study
title: Two sizes of k
paper_table: Table 5 (Linemod)
paper_dataset: Linemod
paper_metrics: [add_or_adds_accuracy]
reference: k16
description: the demo's PR-GCN with k = 16 and k = 8
variants:
  - name: k16
    label: k = 16
    model: {base: demo, type: prgcn}
  - name: k8
    label: k = 8
    model: {base: demo, type: prgcn, k: 8}
    paper: {add_or_adds_accuracy: 90}
"""


def test_a_study_file_of_ones_own_loads_and_lists(tmp_path, capsys):
    path = _write(tmp_path / "my-study.yaml", _MY_STUDY)
    study = get_study(str(path))
    assert study == load_study(path)
    assert study.name == "my-study" and [v.name for v in study.variants] == ["k16", "k8"]
    assert study.variant("k8").model == {**DEMO_CONFIG["model"], "type": "prgcn", "k": 8}
    assert study.variant("k8").paper == {"add_or_adds_accuracy": 90.0}
    assert main(["study", str(path), "--list"]) == 0
    listed = capsys.readouterr().out
    assert "my-study" in listed and "k8" in listed and "90.0" in listed


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("name: my-study", "name: my-study\ncolour: red"), r"unknown key\(s\) \['colour'\]"),
        (
            ("    label: k = 8\n", "    label: k = 8\n    lable: x\n"),
            r"variants\[1\] \('k8'\): unknown key\(s\) \['lable'\]",
        ),
        (("reference: k16\n", ""), r"missing key\(s\) \['reference'\]"),
        (("    label: k = 16\n", ""), r"variants\[0\] \('k16'\): 'label' must be a string"),
        (("model: {base: demo, type: prgcn, k: 8}", "model: [8]"), "'model' must be a mapping"),
        (("{base: demo, type: prgcn}", "{base: nowhere.yaml}"), "nowhere.yaml does not exist"),
        (("reference: k16", "reference: k32"), "reference 'k32' not in"),
    ],
)
def test_a_bad_study_file_names_the_file_and_the_key(tmp_path, change, message):
    old, new = change
    assert old in _MY_STUDY
    path = _write(tmp_path / "bad.yaml", _MY_STUDY.replace(old, new, 1))
    with pytest.raises(ConfigError, match=message) as error:
        load_study(path)
    assert "bad.yaml" in str(error.value) or "my-study" in str(error.value)


def test_the_shipped_studies_are_json_serialisable_as_runs_expect():
    for study in STUDIES.values():
        for variant in study.variants:
            json.dumps(dict(variant.model))  # a run's config is written as YAML/JSON


def test_the_study_file_in_the_docs_loads(tmp_path):
    text = (REPO / "docs" / "studies.md").read_text(encoding="utf-8")
    block = text.split("**Study files.**", 1)[1].split("```yaml\n", 1)[1].split("```", 1)[0]
    study = load_study(_write(tmp_path / "k-sizes.yaml", block))
    assert [v.name for v in study.variants] == ["k16", "k8"]
    assert study.variant("k8").model == {**DEMO_CONFIG["model"], "type": "prgcn", "k": 8}


def test_a_file_read_again_is_an_independent_copy_and_an_edited_file_is_reread(tmp_path):
    path = _write(tmp_path / "r.yaml", "train: {epochs: 3}\n")
    first = read_config_file(path)
    first["train"]["epochs"] = 99  # changing what a read returned changes no later read
    assert read_config_file(path) == {"train": {"epochs": 3}}
    _write(path, "train: {epochs: 40}\n")  # another size: read again, not the parse kept
    assert read_config_file(path) == {"train": {"epochs": 40}}
