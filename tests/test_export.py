"""``veronica export``: the exported policy acts as the run's, runs without this package, and
drives the evaluation's PyBullet rollout to the evaluation's cost."""

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_veronica import load_policy
from torchrl_veronica.cli import main
from torchrl_veronica.collectors import evaluate_policies
from torchrl_veronica.config import load_config
from torchrl_veronica.export import FORMATS, export_policy
from torchrl_veronica.run import run_task

VARIANTS = ("none", "stackelberg")
# torch 2.13 deprecates TorchScript; loading the exported file is what a user does
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")


def _setting(run):
    cfg = load_config(run / "config.yaml")
    task = run_task(cfg)
    ev = cfg.evaluation
    starts = task.sample(
        ev.num_initial_conditions, generator=torch.Generator().manual_seed(ev.seed)
    )
    return cfg, task, starts


def _observations(run, task, starts):
    """The evaluation starts' observations and those along the recorded evaluated rollouts."""
    cfg = load_config(run / "config.yaml")
    traces = torch.load(run / "evaluation.pt", weights_only=True)["traces"]
    goal = starts["goal"][cfg.evaluation.plot_index]
    rows = [task.observation(starts["state"], starts["goal"])]
    for v in VARIANTS:
        x = traces[v]["state"].to(task.dtype)
        rows.append(task.observation(x, goal.expand(x.shape[0], -1)))
    return torch.cat(rows)


def _module_actions(run, variant, obs):
    with torch.no_grad():
        td = TensorDict(observation=obs, batch_size=[obs.shape[0]])
        return load_policy(run, variant)(td)["action"]


def _close(got, want, rel=1e-6):
    """``max |got − want| <= rel · max |want|`` (float32 kernels of another library round
    elementwise differently: the error is relative to the actions' magnitude)."""
    got, want = torch.as_tensor(got).double(), want.double()
    assert got.shape == want.shape
    err = float((got - want).abs().max())
    assert err <= rel * float(want.abs().max()), (err, float(want.abs().max()))


@pytest.fixture(scope="module")
def exported(tiny_run, tmp_path_factory):
    """``{(variant, format): path}`` of both variants in both formats."""
    pytest.importorskip("onnxruntime", reason="the export extra: pip install -e '.[export]'")
    out = tmp_path_factory.mktemp("exports")
    return {
        (v, f): export_policy(tiny_run, v, format=f, out=out / f"{v}{suffix}")["path"]
        for v in VARIANTS
        for f, suffix in FORMATS.items()
    }


def _ort_actions(path, obs):
    import onnxruntime

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return session.run(["action"], {"observation": obs.numpy()})[0]


def test_exported_policies_equal_the_module(tiny_run, exported):
    _, task, starts = _setting(tiny_run)
    obs = _observations(tiny_run, task, starts)
    for v in VARIANTS:
        want = _module_actions(tiny_run, v, obs)
        _close(torch.jit.load(str(exported[v, "torchscript"]))(obs), want)
        _close(_ort_actions(exported[v, "onnx"], obs), want)
        _close(_ort_actions(exported[v, "onnx"], obs[:1]), want[:1])  # the batch size is free
    other = _module_actions(tiny_run, "stackelberg", obs)
    assert not torch.allclose(torch.jit.load(str(exported["none", "torchscript"]))(obs), other)


# A fresh interpreter that cannot import this package (nor tensordict / torchrl; nor torch for
# ONNX): it loads the file and writes the actions for the observations in obs.npy.
_FRESH = """
import sys
BLOCKED = BLOCKED_NAMES
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError("blocked in this test: " + name)
sys.meta_path.insert(0, Block())
import numpy as np
obs = np.load("obs.npy")
LOAD_CODE
np.save("act.npy", act)
print(sorted({m.split(".")[0] for m in sys.modules} & set(BLOCKED + ["torch"])))
"""
_LOAD = {
    "torchscript": """
import torch
act = torch.jit.load(sys.argv[1])(torch.from_numpy(obs)).detach().numpy()
""",
    "onnx": """
import onnxruntime
s = onnxruntime.InferenceSession(sys.argv[1], providers=["CPUExecutionProvider"])
act = s.run(["action"], {"observation": obs})[0]
""",
}


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_exported_policy_runs_without_the_package(tiny_run, exported, fmt, tmp_path):
    _, task, starts = _setting(tiny_run)
    obs = _observations(tiny_run, task, starts)
    np.save(tmp_path / "obs.npy", obs.numpy())
    blocked = ["torchrl_veronica", "tensordict", "torchrl"] + (["torch"] if fmt == "onnx" else [])
    code = _FRESH.replace("BLOCKED_NAMES", repr(blocked)).replace("LOAD_CODE", _LOAD[fmt])
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    path = str(exported["none", fmt])
    out = subprocess.run(
        [sys.executable, "-I", "-c", code, path], cwd=tmp_path, env=env,
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    loaded = eval(out.stdout.strip().splitlines()[-1])
    assert loaded == (["torch"] if fmt == "torchscript" else [])
    _close(np.load(tmp_path / "act.npy"), _module_actions(tiny_run, "none", obs))


def test_sidecar_describes_the_policy(tiny_run, exported):
    """Layout, units, dt and torque limits against hand values and PyBullet's reading of the
    URDF (maxForce of KUKA joints 2, 4, 6: 300 N m)."""
    import pybullet
    import pybullet_data

    cfg = load_config(tiny_run / "config.yaml")
    for fmt in FORMATS:
        meta = json.loads(
            exported["none", fmt].with_name(exported["none", fmt].name + ".json").read_text()
        )
        assert meta["format"] == fmt and meta["variant"] == "none" and meta["seed"] == 0
        assert meta["task"] == "kuka3_reach" and meta["dt"] == 0.01
        assert meta["input"] == {"name": "observation", "shape": ["batch", 9], "dtype": "float32"}
        assert meta["output"] == {"name": "action", "shape": ["batch", 3], "dtype": "float32"}
        joints = ["lbr_iiwa_joint_2", "lbr_iiwa_joint_4", "lbr_iiwa_joint_6"]
        names = [f"q[{j}]" for j in joints] + [f"qd[{j}]" for j in joints]
        names += [f"q_goal[{j}]" for j in joints]
        assert [e["name"] for e in meta["observation"]] == names
        assert [e["kind"] for e in meta["observation"]] == ["q"] * 3 + ["qd"] * 3 + ["goal"] * 3
        assert [e["unit"] for e in meta["observation"]] == ["rad"] * 3 + ["rad/s"] * 3 + ["rad"] * 3
        assert [(e["joint"], e["unit"]) for e in meta["action"]] == [(j, "N m") for j in joints]
        assert meta["config"]["task"]["options"] == {"horizon": 15}
        assert meta["config"]["loss"]["variants"] == list(cfg.loss.variants)
    client = pybullet.connect(pybullet.DIRECT)
    try:
        urdf = os.path.join(pybullet_data.getDataPath(), "kuka_iiwa", "model.urdf")
        body = pybullet.loadURDF(urdf, useFixedBase=True, physicsClientId=client)
        info = [pybullet.getJointInfo(body, j, physicsClientId=client) for j in range(7)]
    finally:
        pybullet.disconnect(client)
    limits = [i[10] for i in info if i[1].decode() in joints]
    assert meta["torque_limits"]["high"] == limits and meta["torque_limits"]["low"] == [
        -f for f in limits
    ]
    extra = {"metadata.json": ""}
    torch.jit.load(str(exported["none", "torchscript"]), _extra_files=extra)
    assert json.loads(extra["metadata.json"])["observation"] == meta["observation"]


class _OnnxPolicy(torch.nn.Module):
    """An onnxruntime session as a TensorDict policy (for the evaluation's rollout)."""

    def __init__(self, path):
        super().__init__()
        import onnxruntime

        self.session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])

    def forward(self, td):
        obs = td.get("observation")
        act = self.session.run(["action"], {"observation": obs.numpy()})[0]
        return td.set("action", torch.from_numpy(act).to(obs))


def test_exported_policy_reproduces_the_evaluations_pybullet_cost(tiny_run, exported):
    """Driven through the evaluation's own rollout code (PyBullet, undisturbed, the run's
    held-out starts), each exported policy gives the run's recorded cost."""
    cfg, task, starts = _setting(tiny_run)
    recorded = torch.load(tiny_run / "evaluation.pt", weights_only=True)["rollouts"]["undisturbed"]
    # the TO baseline rolls out in its own simulator before the policies: any controls will do
    n = starts.batch_size[0]
    baseline = TensorDict(
        action=torch.zeros(n, task.horizon, task.control_dim, dtype=task.dtype),
        cost=torch.zeros(n),
        batch_size=[n],
    )
    policies = {}
    for v in VARIANTS:
        jit = torch.jit.load(str(exported[v, "torchscript"]))
        policies[f"{v}/torchscript"] = TensorDictModule(jit, ["observation"], ["action"])
        policies[f"{v}/onnx"] = _OnnxPolicy(exported[v, "onnx"])
    one = dataclasses.replace(cfg.evaluation, conditions=("undisturbed",))
    got = evaluate_policies(task, policies, starts, one, baseline=baseline)["rollouts"]
    for name, m in got["undisturbed"].items():
        want = recorded[name.split("/")[0]]["cost"]
        torch.testing.assert_close(m["cost"], want, rtol=1e-6, atol=0, msg=name)


def test_errors_name_the_problem(tiny_run, tmp_path, capsys, monkeypatch):
    with pytest.raises(
        ValueError, match=r"format must be one of \['onnx', 'torchscript'\], got 'tf'"
    ):
        export_policy(tiny_run, "none", format="tf")
    with pytest.raises(ValueError, match=r"unknown variant 'jacobian'.*\['none', 'stackelberg'\]"):
        export_policy(tiny_run, "jacobian")
    with pytest.raises(FileNotFoundError, match="no run folder"):
        export_policy(tmp_path / "missing", "none")
    assert main(["export", str(tiny_run), "--variant", "none", "--format", "tf"]) == 2
    assert "format must be one of ['onnx', 'torchscript']" in capsys.readouterr().err
    assert main(["export", str(tiny_run), "--variant", "ppo"]) == 2
    assert "unknown variant 'ppo'" in capsys.readouterr().err
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "onnxscript" else real(n, *a)
    )
    with pytest.raises(ImportError, match=r"\['onnxscript'\].*\.\[export\]"):
        export_policy(tiny_run, "none", format="onnx", out=tmp_path / "p.onnx")


def test_cli_writes_the_file_and_its_sidecar(tiny_run, tmp_path, capsys):
    out = tmp_path / "policy.pt"
    assert main(["export", str(tiny_run), "--variant", "stackelberg", "--out", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    meta = json.loads((tmp_path / "policy.pt.json").read_text())
    assert meta["variant"] == "stackelberg" and meta["format"] == "torchscript"
    _, task, starts = _setting(tiny_run)
    obs = task.observation(starts["state"], starts["goal"])
    _close(torch.jit.load(str(out))(obs), _module_actions(tiny_run, "stackelberg", obs))
