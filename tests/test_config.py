"""Configuration as validated data: every field's type and range checked where a configuration is
made (a preset, a --config file, --set, a checkpoint), with one line naming the field."""

import json
from dataclasses import fields

import pytest

from cgvu import config
from cgvu.config import PRESETS, Config, ModelConfig, TrainConfig, preset


@pytest.mark.parametrize(
    "d, message",
    [
        ({"model": {"use_states": "false"}}, "model.use_states must be true or false, got 'false'"),
        ({"model": {"hidden": 256.9}}, "model.hidden must be an integer, got 256.9"),
        ({"train": {"epochs": "10"}}, "train.epochs must be an integer, got '10'"),
        ({"train": {"lr_g": "1e-3"}}, "train.lr_g must be a number"),
        ({"train": {"lr_g": float("nan")}}, "train.lr_g must be a number"),
        ({"model": {"activation": 1}}, "model.activation must be a string"),
        ({"model": {"activation": "tanh"}}, "model.activation must be one of 'sine', 'relu'"),
        ({"model": {"hidden": 0}}, "model.hidden must be >= 1"),
        ({"model": {"smoothing_weight": 0.4}}, r"model.smoothing_weight must be in \[0, 0.333333\]"),
        ({"model": {"sample_temperature": 0.01}}, "model.sample_temperature must be 0"),
        ({"train": {"ema_decay": 1.0}}, r"train.ema_decay must be in \[0, 1\)"),
        ({"train": {"past_dropout": 1.5}}, r"train.past_dropout must be in \[0, 1\]"),
        ({"train": {"device": "tpu"}}, "train.device must be one of"),
        ({"train": {"room_snr_db_min": 30.0, "room_snr_db_max": 10.0}}, "room_snr_db_min .* must not exceed"),
        ({"train": {"use_gan": 1}}, "train.use_gan must be true or false"),
        ({"model": {"disc_speech": True}, "train": {"use_gan": False}}, "model.disc_speech needs the discriminator"),
    ],
)
def test_a_wrong_type_or_range_is_refused_naming_the_field(d, message):
    with pytest.raises(ValueError, match=message) as e:
        Config.from_dict(json.loads(json.dumps(d)))  # as a --config JSON file gives it
    assert "\n" not in str(e.value)


def test_set_refuses_instead_of_converting():
    with pytest.raises(ValueError, match="train.epochs must be an integer, got 1.9"):
        Config().with_overrides(["train.epochs=1.9"])
    with pytest.raises(ValueError, match="train.epochs takes an integer"):
        Config().with_overrides(["train.epochs=ten"])
    with pytest.raises(ValueError, match="model.use_states takes true/false"):
        Config().with_overrides(["model.use_states=maybe"])
    cfg = Config().with_overrides(["train.lr_g=1", "train.epochs=7", "model.use_states=false", "model.activation=relu"])
    assert cfg.train.lr_g == 1.0 and isinstance(cfg.train.lr_g, float)  # an integer where a number is asked: that number
    assert cfg.train.epochs == 7 and cfg.model.use_states is False and cfg.model.activation == "relu"


def test_every_field_but_the_switches_has_a_rule():
    for cls, rules in ((ModelConfig, config._MODEL_RULES), (TrainConfig, config._TRAIN_RULES)):
        for f in fields(cls):
            assert f.type == "bool" or f.name in rules, f"{cls.__name__}.{f.name} has no range or choices"
        assert set(rules) <= {f.name for f in fields(cls)}, "a rule names no field"


def test_the_defaults_and_every_preset_are_valid_typed_data():
    assert Config() == preset("paper")
    for name, d in PRESETS.items():
        assert set(d) <= {"model", "train"} and all(isinstance(v, dict) for v in d.values()), name
        cfg = preset(name)
        for section, values in d.items():
            for k, v in values.items():
                assert getattr(getattr(cfg, section), k) == v and type(getattr(getattr(cfg, section), k)) is type(
                    getattr(getattr(Config(), section), k)
                ), f"{name}: {section}.{k}"
    assert Config.from_dict(json.loads(preset("default").to_json())) == preset("default")  # a run's config.json


def test_limits_are_defined_once():
    from cgvu import pipeline
    from cgvu.app import inputs
    from cgvu.eval import evaluate
    from cgvu.outputs import render

    assert pipeline.MAX_SAMPLES is config.MAX_SAMPLES and render.MAX_SAMPLES is config.MAX_SAMPLES
    assert evaluate.MAX_SAMPLES is config.MAX_SAMPLES
    assert pipeline.MAX_OUTPUT_FPS is config.MAX_OUTPUT_FPS and inputs.MAX_OUTPUT_FPS is config.MAX_OUTPUT_FPS
