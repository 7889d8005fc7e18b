import pytest
import yaml

from torchrl_veronica.config import (
    RecipeConfig,
    config_to_dict,
    dump_config,
    load_config,
    parse_yaml_value,
)


def test_defaults_and_overrides_are_yaml_typed():
    cfg = load_config(
        {"task": {"name": "kuka3_reach"}},
        ["learner.epochs=3", "learner.lr=1e-4", "policy.hidden=[8, 8]", "learner.grad_clip=1"],
    )
    assert isinstance(cfg, RecipeConfig)
    assert cfg.task.name == "kuka3_reach"
    assert cfg.learner.epochs == 3 and isinstance(cfg.learner.epochs, int)
    assert cfg.learner.lr == 1e-4 and isinstance(cfg.learner.lr, float)
    assert cfg.policy.hidden == (8, 8)
    assert cfg.learner.grad_clip == 1.0
    assert load_config(None, ["learner.grad_clip=null"]).learner.grad_clip is None


def test_scientific_notation_without_dot_is_a_float():
    assert parse_yaml_value("5e-3") == 0.005
    assert parse_yaml_value("1E2") == 100.0
    assert parse_yaml_value("abc") == "abc"


def test_unknown_key_names_it_and_lists_valid_keys(tmp_path):
    with pytest.raises(ValueError, match=r"learner\.epoch.*did you mean 'epochs'.*batch_size"):
        load_config({"learner": {"epoch": 3}})
    with pytest.raises(ValueError, match=r"'bogus'.*valid keys: seed, seeds, task"):
        load_config({"bogus": 1})
    with pytest.raises(ValueError, match=r"admm\.rhox"):
        load_config(None, ["admm.rhox=1"])
    with pytest.raises(ValueError, match=r"nosection"):
        load_config(None, ["nosection.x=1"])


def test_wrong_types_name_the_key():
    with pytest.raises(ValueError, match=r"learner\.epochs must be an int, got 'many'"):
        load_config({"learner": {"epochs": "many"}})
    with pytest.raises(ValueError, match=r"learner\.epochs must be an int"):
        load_config({"learner": {"epochs": 2.5}})
    with pytest.raises(ValueError, match=r"learner\.progress must be a bool"):
        load_config({"learner": {"progress": 1}})
    with pytest.raises(ValueError, match=r"policy\.hidden\[1\] must be an int"):
        load_config(None, ["policy.hidden=[8, x]"])
    with pytest.raises(ValueError, match=r"task must be a mapping"):
        load_config({"task": 3})


def test_bad_values_and_variants():
    with pytest.raises(ValueError, match=r"loss\.variants.*'none'.*got 'sar'"):
        load_config(None, ["loss.variants=[none, sar]"])
    with pytest.raises(ValueError, match=r"learner\.lr must be > 0"):
        load_config(None, ["learner.lr=0"])
    with pytest.raises(ValueError, match=r"evaluation\.conditions"):
        load_config(None, ["evaluation.conditions=[windy]"])
    with pytest.raises(ValueError, match="must look like"):
        load_config(None, ["learner.epochs"])


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nope\.yaml"):
        load_config(tmp_path / "nope.yaml")


def test_roundtrip_through_yaml(tmp_path):
    cfg = load_config(None, ["seed=3", "loss.variants=[none, stackelberg]"])
    path = dump_config(cfg, tmp_path / "config.yaml")
    again = load_config(path)
    assert again == cfg
    assert yaml.safe_load(path.read_text())["loss"]["variants"] == ["none", "stackelberg"]
    assert config_to_dict(again)["seed"] == 3


@pytest.mark.parametrize("name", ["quick.yaml", "cartpole_swingup.yaml", "kuka3_reach.yaml"])
def test_shipped_recipes_load(name):
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "recipes" / name
    cfg = load_config(path)
    assert cfg.evaluation.num_initial_conditions == 100
