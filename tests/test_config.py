import pytest
import torch
import yaml
from tensordict import TensorDict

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


# The paper's settings (Appendix C), written out by hand: the recipes must carry them.
PAPER_SETTINGS = {
    "kuka5_reach.yaml": dict(
        task="kuka5_reach", n=5000, obs=15, kind="mlp", hidden=[64, 64, 64], epochs=300,
        step_size=5e-3, grad_clip=None, unstable=2.0,
    ),
    "kuka7_reach.yaml": dict(
        task="kuka7_reach", n=25000, obs=21, kind="residual_mlp", hidden=[256, 256, 256],
        epochs=100, step_size=1e-4, grad_clip=1.0, unstable=3.0, horizon=200,
    ),
    "kuka_pick_place.yaml": dict(
        task="kuka_pick_place", n=5000, obs=10, kind="mlp", hidden=[64, 64], epochs=300,
        step_size=5e-3, grad_clip=None, unstable=2.0, payload=5.0,
    ),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(PAPER_SETTINGS))
def test_paper_recipes_and_their_cpu_companions(name):
    from pathlib import Path

    from torchrl_veronica.pipeline import build_policy
    from torchrl_veronica.tasks import make_task

    want = PAPER_SETTINGS[name]
    root = Path(__file__).resolve().parents[1] / "recipes"
    full = load_config(root / name)
    small = load_config(root / name.replace(".yaml", "_cpu.yaml"))
    for cfg in (full, small):
        assert cfg.task.name == want["task"]
        assert (cfg.policy.kind, list(cfg.policy.hidden)) == (want["kind"], want["hidden"])
        assert (cfg.loss.epsilon, cfg.loss.num_steps, cfg.loss.step_size) == (
            5e-3, 1, want["step_size"],
        )  # fmt: skip
        assert cfg.learner.grad_clip == want["grad_clip"]
        assert cfg.learner.averaging_fraction == 0.25
        assert cfg.evaluation.unstable_factor == want["unstable"]
        assert cfg.evaluation.mass_offset == -0.25
        task = make_task(cfg.task.name, **cfg.task.options)
        assert task.obs_dim == want["obs"]
        assert task.horizon == want.get("horizon", 300)
        if "payload" in want:
            assert task.bullet.payload_mass == want["payload"]
        policy = build_policy(cfg, task)
        out = policy(TensorDict(observation=torch.zeros(2, task.obs_dim), batch_size=[2]))
        assert out["action"].shape == (2, task.control_dim)
    assert (full.task.num_initial_conditions, full.learner.epochs) == (want["n"], want["epochs"])
    assert small.task.num_initial_conditions < full.task.num_initial_conditions
