"""One typed config path: `KEY=VALUE` (positional or --set) -> TrainConfig -> the model's config, each value
typed once against its field; train_config.json as stored before (model_overrides as "key=value" strings)
still loads."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from omega0.overrides import OverrideError
from omega0.training.config import TrainConfig, resolve_config
from omega0.training.recipes import cache_command_suffix, model_config

OLD_CONFIGS = json.loads((Path(__file__).parents[1] / "fixtures" / "train_config_old.json").read_text())


def _printed(argv, capsys) -> dict:
    from omega0.cli import main

    assert main(["train", *argv, "--print-config"]) == 0
    return json.loads(capsys.readouterr().out)


def test_positional_and_set_overrides_are_the_same_parser(capsys):
    items = ["lr=3e-4", "model.dit.depth=3", "model.use_state=false", "views=observation.images.ego"]
    positional = _printed(["stage3", *items], capsys)
    with_set = _printed(["stage3", *(a for kv in items for a in ("--set", kv))], capsys)
    mixed = _printed(["stage3", items[0], items[1], "--set", items[2], "--set", items[3]], capsys)
    assert positional == with_set == mixed == json.loads(json.dumps(resolve_config("tiny", "stage3", items).to_dict()))
    assert positional["lr"] == 3e-4 and positional["model_overrides"] == {"dit.depth": 3, "use_state": False}


def test_a_nested_model_key_is_typed_once_and_reaches_the_model():
    cfg = resolve_config("tiny", "stage3", ["model.dit.depth=3", "model.encoders.vlm.tokens=6",
                                            "model.diffusion.sample_noise_scale=0", "model.use_rtc=false"])
    assert cfg.model_overrides == (("dit.depth", 3), ("encoders.vlm.tokens", 6),
                                   ("diffusion.sample_noise_scale", 0.0), ("use_rtc", False))
    mc = model_config(cfg)
    assert (mc.dit.depth, mc.encoders.vlm.tokens, mc.diffusion.sample_noise_scale) == (3, 6, 0.0)
    assert mc.use_rtc is False  # the user's model.* wins over the stage's own setting
    # the command printed for a missing cache reads back as the same config
    again = resolve_config("tiny", "stage3", cache_command_suffix(cfg).split()[2:])
    assert again.model_overrides == cfg.model_overrides


@pytest.mark.parametrize(("items", "message"), [
    (["batchsize=3"], "batchsize: unknown TrainConfig field 'batchsize' (did you mean 'batch_size'?)"),
    (["steps=many"], "steps: expected int, got 'many'"),
    (["ema=maybe"], "ema: expected bool (true/false), got 'maybe'"),
    (["model.dit.dpth=3"], "model.dit.dpth: unknown ActionDiTConfig field 'dpth' (did you mean 'depth'?)"),
    (["model.dit.depth=deep"], "model.dit.depth: expected int, got 'deep'"),
    (["model.horizon.x=1"], "model.horizon.x: model.horizon is int and has no field 'x'"),
    (["policy=act", "model.kl_weight=x"], "model.kl_weight: expected float, got 'x'"),  # typed as the baseline's
    (["policy=act", "model.dit.depth=3"], "model.dit.depth: unknown ACTConfig field 'dit'"),
    (["model_overrides=horizon=16"], "model_overrides: set the model's fields as model.KEY=VALUE"),
])
def test_a_bad_key_or_value_is_refused_naming_it_and_its_type(items, message):
    with pytest.raises(OverrideError) as err:
        resolve_config("tiny", "stage3", items)
    assert message in str(err.value)


def test_the_cli_refuses_a_bad_model_value_in_one_line(capsys):
    from omega0.cli import main

    assert main(["train", "stage2", "--set", "model.dit.depth=deep"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "model.dit.depth: expected int, got 'deep'" in err


def test_stage1_types_model_overrides_against_the_action_vlm_and_applies_them(tiny_dataset):
    from omega0.training.recipes import make_recipe

    with pytest.raises(OverrideError, match="model.horizon: unknown ActionVLMConfig field 'horizon'"):
        resolve_config("tiny", "stage1", ["model.horizon=16"])
    cfg = resolve_config("tiny", "stage1", [f"datasets={tiny_dataset}", "model.feature_tokens=4",
                                            "model.image_size=96"])
    assert cfg.model_overrides == (("feature_tokens", 4), ("image_size", 96))
    recipe = make_recipe(cfg)
    assert recipe.describe["vlm_config"]["feature_tokens"] == 4 and recipe.describe["vlm_config"]["image_size"] == 96


@pytest.mark.parametrize("name", ["tiny_stage3_oracle", "sim_stage3_bench_row"])
def test_a_stored_old_style_train_config_loads(name):
    """train_config.json / trainer_state.json of runs trained before: model_overrides ["key=value", ...]."""
    stored = OLD_CONFIGS[name]
    cfg = TrainConfig.from_dict(stored)
    old_items = [f"model.{kv}" for kv in stored["model_overrides"]]
    plain = {k: v for k, v in stored.items() if k != "model_overrides"}
    assert {k: v for k, v in json.loads(json.dumps(cfg.to_dict())).items() if k in plain} == plain
    assert dict(cfg.model_overrides) == dict(resolve_config(cfg.name, cfg.stage, old_items).model_overrides)
    assert TrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg  # what is stored now reads back
    mc = model_config(cfg)
    for key, value in cfg.model_overrides:
        obj = mc
        for part in key.split("."):
            obj = getattr(obj, part)
        assert obj == value


def test_the_model_overrides_of_an_old_stage1_config_are_dropped_as_they_were_ignored():
    stored = {**OLD_CONFIGS["tiny_stage3_oracle"], "stage": "stage1", "model_overrides": ["horizon=16"]}
    assert TrainConfig.from_dict(stored).model_overrides == ()
