"""The shipped-policy recipe's mixture weights: every task the same share of the batches."""

import pytest


@pytest.fixture(scope="module")
def recipe(load_script):
    return load_script("train_sim_policy")


def test_balanced_weights_give_each_task_its_share(recipe):
    tasks = ["pick_and_place", "pick_and_place", "wipe_table", "mop_floor"]
    frames = [15_000, 30_000, 9_000, 20_000]
    w = recipe.balanced_weights(tasks, frames, pick_and_place_share=2.0)
    assert sum(w) == pytest.approx(1.0)
    assert w[0] + w[1] == pytest.approx(0.5)  # 2 / (2 + 1 + 1)
    assert w[2] == pytest.approx(0.25) and w[3] == pytest.approx(0.25)  # sizes do not matter across tasks
    assert w[1] / w[0] == pytest.approx(2.0)  # within a task: by frames


def test_recipe_rejects_an_extra_dataset_without_its_task(recipe, tmp_path):
    data = tmp_path / "data"
    for name, *_ in recipe.DATA:
        (data / name).mkdir(parents=True)  # present, so the recipe records nothing
    with pytest.raises(SystemExit, match="TASK=DIR"):
        recipe.main(["--out", str(tmp_path), "--data", str(data), "--extra-dataset", f"no_such_task={data}"])
    with pytest.raises(SystemExit, match="TASK=DIR"):  # a task, but no dataset there
        recipe.main(["--out", str(tmp_path), "--data", str(data), "--extra-dataset", f"wipe_table={tmp_path}"])


def test_install_replaces_the_shipped_policy_without_its_training_state(recipe, tmp_path, monkeypatch):
    monkeypatch.setattr(recipe, "ROOT", tmp_path)
    assets = tmp_path / "src" / "omega0" / "sim" / "assets"
    (assets / "policy").mkdir(parents=True)
    (assets / "policy" / "stale.json").write_text("{}")
    ckpt, vision = tmp_path / "run" / "step-00000010", tmp_path / "vision"
    for d, files in ((ckpt, ("config.json", "model.safetensors", "optimizer.safetensors", "trainer_state.json")),
                     (vision, ("config.json", "model.safetensors"))):
        d.mkdir(parents=True)
        for f in files:
            (d / f).write_text(f)
    recipe.install(ckpt, vision)
    assert sorted(p.name for p in (assets / "policy").iterdir()) == ["config.json", "model.safetensors"]
    assert sorted(p.name for p in (assets / "vision").iterdir()) == ["config.json", "model.safetensors"]
    assert sorted(p.name for p in assets.iterdir()) == ["policy", "vision"]  # no temporary or old copy left
