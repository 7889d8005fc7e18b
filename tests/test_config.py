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
    with pytest.raises(ValueError, match=r"learner\.lr must be a finite number > 0, got 0.0"):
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


# ---------------------------------------------------------------- malformed YAML (issue 13)
# (file text, line, column, problem): positions counted by hand, 1-based as editors show them.
MALFORMED = [
    # the flow list opened on line 2 meets "learner:" (col 8 is the colon)
    ("loss:\n  epsilon: [1, 2\nlearner:\n  epochs: 3\n", 3, 8, "expected ',' or ']'"),
    # "learner" indented by one space under the "task" mapping
    ("task:\n  name: kuka3_reach\n learner: 3\n", 3, 2, "expected <block end>"),
    # a tab cannot indent YAML
    ("task:\n  name: kuka3_reach\n\tx: 1\n", 3, 1, "found character '\\t'"),
    # a key given twice (PyYAML would silently keep the last one)
    ("task:\n  name: kuka3_reach\n  name: cartpole_swingup\n", 3, 3, "key 'name' is given twice"),
    # an unterminated quoted string runs to the end of the file
    ("task:\n  name: 'kuka3_reach\n", 3, 1, "found unexpected end of stream"),
]


@pytest.mark.parametrize("text, line, column, problem", MALFORMED)
def test_malformed_yaml_is_one_line_naming_file_line_and_column(
    tmp_path, text, line, column, problem
):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        load_config(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"recipe {str(path)!r}, line {line}, column {column}: invalid YAML: ")
    assert problem in msg


def test_recipe_that_is_not_a_mapping(tmp_path):
    path = tmp_path / "list.yaml"
    path.write_text("- a\n- b\n")
    with pytest.raises(ValueError, match=r"list\.yaml' must be a YAML mapping.*got a list"):
        load_config(path)


def test_malformed_override_value_names_the_override():
    with pytest.raises(ValueError, match=r"^override 'policy\.hidden=\[8,': invalid YAML value"):
        load_config(None, ["policy.hidden=[8,"])


# ------------------------------------------- value ranges, every section (issue 13)
# (override, the whole expected message): the key as section.key, what is allowed, the value.
BAD_VALUES = [
    ("seed=-1", "seed must be an integer in [0, 2**63), got -1"),
    ("seeds=[0, -3]", "seeds[1] must be an integer in [0, 2**63), got -3"),
    ("seeds=[1, 2, 1]", "seeds lists [1] more than once, got (1, 2, 1)"),
    ("task.num_initial_conditions=0", "task.num_initial_conditions must be >= 1, got 0"),
    (
        "task.name=moon_lander",
        "task.name must be one of ['cartpole_swingup', 'hopper_hop', 'kuka3_reach', "
        "'kuka5_reach', 'kuka7_reach', 'kuka_pick_place', 'urdf_reach'], got 'moon_lander'",
    ),
    (
        "task.options={horizon: -5}",
        "task.options {'horizon': -5} for task 'kuka3_reach': horizon must be a positive "
        "integer, got -5",
    ),
    ("teacher.max_iterations=0", "teacher.max_iterations must be >= 1, got 0"),
    ("teacher.tolerance=-1e-6", "teacher.tolerance must be a finite number >= 0, got -1e-06"),
    ("teacher.mu_init=.nan", "teacher.mu_init must be a finite number >= 0, got nan"),
    (
        "teacher.regularization=states",
        "teacher.regularization must be 'both', 'state' or 'control', got 'states'",
    ),
    (
        "teacher.box_gains=never",
        "teacher.box_gains must be 'after_full_step' or 'always', got 'never'",
    ),
    ("teacher.backend=dask", "teacher.backend must be 'local' or 'ray', got 'dask'"),
    ("teacher.num_workers=0", "teacher.num_workers must be >= 1, got 0"),
    ("teacher.ray_address=' '", "teacher.ray_address must be null or a Ray address, got ' '"),
    (
        "teacher.chunk_size=0",
        "teacher.chunk_size must be null (one batch) or a batch size >= 1, got 0",
    ),
    (
        "teacher.max_batch=0",
        "teacher.max_batch must be null (every active problem) or a number of problems >= 1, got 0",
    ),
    ("admm.rho_x=0", "admm.rho_x must be a finite number > 0, got 0.0"),
    ("admm.rho_u=.inf", "admm.rho_u must be a finite number > 0, got inf"),
    ("admm.pl_lr=-0.01", "admm.pl_lr must be a finite number > 0, got -0.01"),
    ("admm.pl_tolerance=0", "admm.pl_tolerance must be a finite number > 0, got 0.0"),
    ("admm.max_iterations=0", "admm.max_iterations must be >= 1, got 0"),
    ("admm.patience=0", "admm.patience must be >= 1, got 0"),
    ("admm.pl_max_iterations=-1", "admm.pl_max_iterations must be >= 0, got -1"),
    ("admm.relabel_states=-2", "admm.relabel_states must be >= 0, got -2"),
    (
        "admm.relabel_warm_start=expert",
        "admm.relabel_warm_start must be 'task', 'policy', 'demonstration' or 'best', got 'expert'",
    ),
    (
        "admm.relabel_env=mujoco",
        "admm.relabel_env must be 'model' or 'pybullet', got 'mujoco'",
    ),
    ("admm.relabel_noise=-0.1", "admm.relabel_noise must be a finite number >= 0, got -0.1"),
    (
        "admm.relabel_starts=new",
        "admm.relabel_starts must be 'training' or 'fresh', got 'new'",
    ),
    ("admm.select=best", "admm.select must be 'q_bc', 'last' or 'validation', got 'best'"),
    ("admm.validation_starts=0", "admm.validation_starts must be >= 1, got 0"),
    (
        "admm.validation_env=mujoco",
        "admm.validation_env must be 'model' or 'pybullet', got 'mujoco'",
    ),
    ("policy.kind=transformer", "policy.kind must be 'mlp' or 'residual_mlp', got 'transformer'"),
    ("policy.hidden=[8, 0]", "policy.hidden[1] must be a layer size >= 1, got 0"),
    (
        "policy.activation=sigmoid",
        "policy.activation must be 'elu', 'gelu', 'relu', 'silu', 'softplus' or 'tanh', "
        "got 'sigmoid'",
    ),
    (
        "policy={kind: residual_mlp, hidden: [64, 32]}",
        "policy.hidden must list >= 2 sizes with hidden[0] == hidden[-1] for policy.kind "
        "'residual_mlp' (the skip connection), got [64, 32]",
    ),
    ("loss.epsilon=-1", "loss.epsilon must be a finite number >= 0, got -1.0"),
    ("loss.alpha=-0.5", "loss.alpha must be a finite number >= 0, got -0.5"),
    ("loss.step_size=-5e-3", "loss.step_size must be a finite number >= 0, got -0.005"),
    ("loss.init_std=.inf", "loss.init_std must be a finite number >= 0, got inf"),
    ("loss.num_steps=0", "loss.num_steps must be >= 1, got 0"),
    ("loss.follower=rmsprop", "loss.follower must be 'sgd' or 'adam', got 'rmsprop'"),
    (
        "loss.variants=[]",
        "loss.variants must list at least one of "
        "['none', 'gaussian', 'adversarial', 'stackelberg', 'jacobian', 'ppo'], got ()",
    ),
    (
        "loss.variants=[none, sar]",
        "loss.variants[1] must be one of "
        "['none', 'gaussian', 'adversarial', 'stackelberg', 'jacobian', 'ppo'], got 'sar'",
    ),
    (
        "loss.variants=[none, gaussian, none]",
        "loss.variants lists ['none'] more than once, got ('none', 'gaussian', 'none')",
    ),
    ("learner.epochs=0", "learner.epochs must be >= 1, got 0"),
    ("learner.batch_size=0", "learner.batch_size must be >= 1, got 0"),
    ("learner.lr=.nan", "learner.lr must be a finite number > 0, got nan"),
    ("learner.weight_decay=-0.01", "learner.weight_decay must be a finite number >= 0, got -0.01"),
    ("learner.grad_clip=0", "learner.grad_clip must be a finite number > 0, got 0.0"),
    (
        "learner.averaging_fraction=1.5",
        "learner.averaging_fraction must be a finite number in [0, 1], got 1.5",
    ),
    (
        "learner.logger=mlflow",
        "learner.logger must be 'csv', 'tensorboard', 'wandb' or 'none', got 'mlflow'",
    ),
    ("learner.storage=gpu", "learner.storage must be 'memory' or 'disk', got 'gpu'"),
    (
        "evaluation.num_initial_conditions=0",
        "evaluation.num_initial_conditions must be >= 1, got 0",
    ),
    ("evaluation.seed=-10", "evaluation.seed must be an integer in [0, 2**63), got -10"),
    (
        "evaluation.conditions=[]",
        "evaluation.conditions must list at least one of "
        "['undisturbed', 'sensor_noise', 'transition_noise', 'model_mismatch'], got ()",
    ),
    (
        "evaluation.conditions=[windy]",
        "evaluation.conditions[0] must be one of "
        "['undisturbed', 'sensor_noise', 'transition_noise', 'model_mismatch'], got 'windy'",
    ),
    (
        "evaluation.conditions=[sensor_noise, sensor_noise]",
        "evaluation.conditions lists ['sensor_noise'] more than once, "
        "got ('sensor_noise', 'sensor_noise')",
    ),
    (
        "evaluation.sensor_noise_zeta=-0.01",
        "evaluation.sensor_noise_zeta must be a finite number >= 0, got -0.01",
    ),
    (
        "evaluation.transition_noise_zeta=.nan",
        "evaluation.transition_noise_zeta must be a finite number >= 0, got nan",
    ),
    ("evaluation.mass_offset=-.inf", "evaluation.mass_offset must be a finite number, got -inf"),
    (
        "evaluation.unstable_factor=0",
        "evaluation.unstable_factor must be a finite number > 0, got 0.0",
    ),
    (
        "evaluation.plot_index=100",
        "evaluation.plot_index must be in [0, evaluation.num_initial_conditions = 100), got 100",
    ),
    ("evaluation.plot_joint=-1", "evaluation.plot_joint must be a state index >= 0, got -1"),
    # kuka3_reach's state is 3 joint angles + 3 velocities
    (
        "evaluation.plot_joint=6",
        "evaluation.plot_joint must be a state index in [0, 6) for task 'kuka3_reach', got 6",
    ),
]


@pytest.mark.parametrize("override, message", BAD_VALUES, ids=[b[0] for b in BAD_VALUES])
def test_out_of_range_values_name_section_key_value_and_range(override, message):
    import re

    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        load_config({"task": {"name": "kuka3_reach"}}, [override])


@pytest.mark.parametrize("warm_start", ["demonstration", "best"])
def test_fresh_relabel_starts_need_a_warm_start_without_a_demonstration(warm_start):
    """A fresh DAgger start has no demonstration to continue: refused, naming both keys."""
    import re

    over = ["admm.relabel_states=1", "admm.relabel_starts=fresh"]
    msg = (
        "admm.relabel_starts 'fresh' needs admm.relabel_warm_start 'task' or 'policy' (a fresh "
        f"start has no demonstration), not {warm_start!r}, got 'fresh'"
    )
    with pytest.raises(ValueError, match=f"^{re.escape(msg)}$"):
        load_config(
            {"task": {"name": "kuka3_reach"}}, [*over, f"admm.relabel_warm_start={warm_start}"]
        )
    for ok in ("task", "policy"):
        load_config({"task": {"name": "kuka3_reach"}}, [*over, f"admm.relabel_warm_start={ok}"])


@pytest.mark.parametrize(
    "override",
    [
        "loss.epsilon=0",
        "loss.alpha=0",
        "loss.init_std=0",
        "teacher.tolerance=0",
        "learner.averaging_fraction=1",
        "learner.weight_decay=0",
        "evaluation.sensor_noise_zeta=0",
        "evaluation.mass_offset=-5",
        "evaluation.plot_joint=5",
        "evaluation.plot_index=99",
        "admm.relabel_states=0",
        "policy={kind: residual_mlp, hidden: [16, 8, 16]}",
        "policy.activation=relu",
        "policy.hidden=[]",
        "seeds=[0, 1, 2]",
    ],
)
def test_boundary_values_are_accepted(override):
    load_config({"task": {"name": "kuka3_reach"}}, [override])


def test_ray_backend_needs_the_ray_package(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a)
    )
    with pytest.raises(ValueError, match=r"^teacher\.backend 'ray' needs the ray package"):
        load_config(None, ["teacher.backend=ray"])
    assert load_config(None, ["teacher.backend=local"]).teacher.backend == "local"


def test_evaluation_split_picks_the_starts_seed_and_the_report_names_both():
    """Settings are chosen on the validation starts (``validation_seed``) and the reported
    numbers come from the test starts (``seed``); the two seeds must differ."""
    from torchrl_veronica.pipeline import report_settings

    cfg = load_config({"task": {"name": "kuka3_reach"}})
    ev = cfg.evaluation
    assert (ev.split, ev.seed, ev.validation_seed, ev.starts_seed) == ("test", 20000, 10000, 20000)
    assert ev.resolved().seed == 20000
    val = load_config(cfg, ["evaluation.split=validation"]).evaluation
    assert val.starts_seed == 10000 and val.resolved().seed == 10000 and val.seed == 20000
    text = report_settings(load_config(cfg, ["evaluation.split=validation"]))["evaluation starts"]
    assert text.startswith("100 held-out validation starts, seed 10000")
    assert "test starts: seed 20000" in text and "validation starts" in text
    with pytest.raises(ValueError, match=r"evaluation\.split must be 'test' or 'validation'"):
        load_config(cfg, ["evaluation.split=train"])
    with pytest.raises(ValueError, match=r"validation_seed must differ from evaluation\.seed"):
        load_config(cfg, ["evaluation.seed=10000", "evaluation.split=validation"])
    # a run folder from before the split (seed 10000, no validation_seed) still loads
    assert load_config(cfg, ["evaluation.seed=10000"]).evaluation.starts_seed == 10000


def test_session8_recipe_values():
    """Pick-and-place on the real iiwa 14's torque limits with standardized action units; the
    cart-pole companion's DAgger / validation settings (docs/reproduction.md §14), its 2x128
    network, 200 epochs and nearest-neighbour warm start (§18)."""
    from pathlib import Path

    from torchrl_veronica.tasks import make_task

    recipes = Path(__file__).resolve().parents[1] / "recipes"
    for name in ("kuka_pick_place.yaml", "kuka_pick_place_cpu.yaml"):
        cfg = load_config(recipes / name)
        assert cfg.task.options["torque_limits"] == "iiwa14"
        assert cfg.loss.action_units == "standardized" and cfg.policy.normalize
        task = make_task(cfg.task.name, **cfg.task.options)
        assert task.control_high.tolist() == [320.0, 176.0, 40.0]
    cp = load_config(recipes / "cartpole_swingup_cpu.yaml")
    assert cp.policy.hidden == (128, 128) and cp.admm.relabel_states == 4
    assert cp.learner.epochs == 200 and cp.teacher.neighbour_seeds == 64
    assert cp.admm.select == "validation" and cp.loss.action_units == "standardized"
    # session 15 (§21): the costlier control and the DDP-gain augmentation, on the circle
    assert cp.task.options == {"wrap_angle": True, "R": 0.1} and cp.learner.feedback_noise == 0.1
    assert make_task(cp.task.name, **cp.task.options).R.flatten().tolist() == pytest.approx([0.1])
    assert (cp.evaluation.split, cp.evaluation.seed, cp.evaluation.validation_seed) == (
        "test",
        20000,
        10000,
    )
    for path in sorted(recipes.glob("*.yaml")):  # every recipe: test starts, their own seed
        ev = load_config(path).evaluation
        assert (ev.split, ev.seed, ev.validation_seed) == ("test", 20000, 10000), path.name


def test_session9_kuka5_recipes_use_standardized_units():
    """kuka5's action units, chosen on the validation starts (docs/reproduction.md §15)."""
    from pathlib import Path

    recipes = Path(__file__).resolve().parents[1] / "recipes"
    for name in ("kuka5_reach.yaml", "kuka5_reach_cpu.yaml"):
        cfg = load_config(recipes / name)
        assert cfg.loss.action_units == "standardized" and cfg.policy.normalize
