"""Config: dataclasses <-> YAML/JSON files, ``a.b=c`` overrides, validation messages."""

from __future__ import annotations

import dataclasses
import json

import pytest

from prgcn_modules.engine.config import (
    DataConfig,
    RunConfig,
    TrainConfig,
    apply_overrides,
    config_from_dict,
    config_to_dict,
    load_config,
    parse_override,
    read_config_file,
    save_config,
    validate_section,
)
from prgcn_modules.errors import ConfigError


def test_defaults_are_the_papers():
    config = RunConfig()
    assert config.train.optim.lr == pytest.approx(1e-4)
    assert config.train.optim.lr_decay == pytest.approx(0.3)
    assert config.train.optim.lr_decay_at == pytest.approx(0.5)
    assert config.train.prn_batch_size == 48
    assert config.data.num_points == 100
    assert config.eval.threshold_fraction == pytest.approx(0.1)
    assert config.eval.adds_threshold == pytest.approx(0.02)


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_file_and_overrides_round_trip(tmp_path, suffix):
    config = load_config(
        overrides=[
            "train.epochs=3",
            "train.optim.lr=3e-4",
            "train.bf16=true",
            "data.scene_ids=[1, 2]",
            "data.root=/data/lmo",
            "model.num_refined=64",
            "train.time_budget_s=null",
        ]
    )
    assert config.train.epochs == 3
    assert config.train.optim.lr == pytest.approx(3e-4)  # YAML reads "3e-4" as a string
    assert config.train.bf16 is True
    assert config.data.scene_ids == (1, 2)
    assert config.data.root == "/data/lmo"
    assert config.model == {"type": "prgcn", "num_refined": 64}  # model.type filled in
    path = save_config(config, tmp_path / f"config{suffix}")
    again = load_config(path)
    assert again == config
    # the file then the overrides: later wins
    third = load_config(path, overrides=["train.epochs=7"])
    assert third.train.epochs == 7
    assert third.train.optim.lr == pytest.approx(3e-4)


def test_config_to_dict_is_json_ready():
    data = config_to_dict(RunConfig())
    text = json.dumps(data)
    assert config_from_dict(RunConfig, json.loads(text)) == RunConfig()


def test_unknown_key_is_named_with_a_suggestion():
    with pytest.raises(ConfigError, match=r"unknown config key 'train\.epoch'.*'train\.epochs'"):
        load_config(overrides=["train.epoch=3"])
    with pytest.raises(ConfigError, match=r"unknown config key 'train\.optim\.learning_rate'"):
        config_from_dict(RunConfig, {"train": {"optim": {"learning_rate": 1.0}}})
    with pytest.raises(ConfigError, match=r"unknown config key 'bogus'"):
        config_from_dict(RunConfig, {"bogus": 1})


def test_unknown_key_in_file_names_it(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("data:\n  num_point: 50\n")
    with pytest.raises(ConfigError, match=r"'data\.num_point'.*'data\.num_points'"):
        load_config(path)


@pytest.mark.parametrize(
    ("override", "pattern"),
    [
        ("train.epochs=many", r"'train\.epochs' must be an integer; got 'many'"),
        ("train.epochs=2.5", r"'train\.epochs' must be an integer"),
        ("train.bf16=maybe", r"'train\.bf16' must be true or false"),
        ("train.optim.lr=fast", r"'train\.optim\.lr' must be a number"),
        ("train.optim.betas=[0.9]", r"'train\.optim\.betas' must have 2 items"),
        ("train.epochs", r"must look like key\.sub=value"),
        ("=3", r"must look like key\.sub=value"),
        ("train=3", r"'train' must be a mapping of TrainConfig fields"),
        ("train.epochs.x=3", r"'train\.epochs' is a value, not a section"),
    ],
)
def test_bad_values_are_refused(override, pattern):
    with pytest.raises(ConfigError, match=pattern):
        load_config(overrides=["train.epochs=2", override])


def test_parse_override_types():
    assert parse_override("a.b=3") == (("a", "b"), 3)
    assert parse_override("a=null") == (("a",), None)
    assert parse_override("a=[1, 2]") == (("a",), [1, 2])
    assert parse_override("a=x=y") == (("a",), "x=y")
    assert parse_override("a=") == (("a",), "")


def test_apply_overrides_does_not_mutate_its_input():
    data = {"train": {"epochs": 1}}
    result = apply_overrides(data, ["train.epochs=2", "eval.batch_size=4"])
    assert data == {"train": {"epochs": 1}}
    assert result == {"train": {"epochs": 2}, "eval": {"batch_size": 4}}


def test_read_config_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        read_config_file(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match=r"bad\.json is not valid JSON"):
        read_config_file(bad)
    listed = tmp_path / "list.yaml"
    listed.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="must hold a mapping; got list"):
        read_config_file(listed)
    other = tmp_path / "config.toml"
    other.write_text("")
    with pytest.raises(ConfigError, match=r"must end in \.yaml, \.yml or \.json"):
        read_config_file(other)
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert load_config(empty) == RunConfig()


def test_base_then_file(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("train:\n  epochs: 5\n")
    config = load_config(path, base={"train": {"epochs": 1, "batch_size": 2}})
    assert config.train.epochs == 5
    assert config.train.batch_size == 2


def test_validate_section_for_a_foreign_dataclass():
    @dataclasses.dataclass(frozen=True)
    class ModelConfig:
        num_points: int = 100
        use_prn: bool = True

    built = validate_section(ModelConfig, {"num_points": "50"}, "model")
    assert built == ModelConfig(num_points=50)
    with pytest.raises(ConfigError, match=r"unknown config key 'model\.use_pr'.*'model\.use_prn'"):
        validate_section(ModelConfig, {"use_pr": False}, "model")
    assert validate_section(ModelConfig, built, "model") is built


def test_optional_and_nested_sections():
    config = config_from_dict(TrainConfig, {"max_steps_per_epoch": None, "schedule": {}})
    assert config.max_steps_per_epoch is None
    data = config_from_dict(DataConfig, {"synth": {"num_scenes": 2}})
    assert data.synth.num_scenes == 2
    with pytest.raises(ConfigError, match=r"'data\.synth' must be a mapping"):
        config_from_dict(RunConfig, {"data": {"synth": 3}})


def test_native_bf16_is_read_from_the_cpu_flags(tmp_path):
    from prgcn_modules.engine.config import cpu_has_native_bf16

    amx = tmp_path / "amx"
    amx.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f amx_bf16 amx_tile\n")
    avx512 = tmp_path / "avx512"
    avx512.write_text("processor\t: 0\nflags\t\t: fpu avx2 avx512f avx512_bf16\n")
    avx2 = tmp_path / "avx2"
    avx2.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f\nbugs\t\t: amx_bf16\n")
    assert cpu_has_native_bf16(amx) and cpu_has_native_bf16(avx512)
    assert not cpu_has_native_bf16(avx2)  # only the flags line counts
    assert not cpu_has_native_bf16(tmp_path / "missing")
    assert isinstance(cpu_has_native_bf16(), bool)
