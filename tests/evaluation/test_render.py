"""`veronica render`: a GIF of the evaluation's own rollouts, linked from report.md."""

from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from torchrl_veronica.cli import main
from torchrl_veronica.pipeline import run_recipe

ROOT = Path(__file__).resolve().parents[2]
TINY = [
    "task.options={horizon: 12}",
    "task.num_initial_conditions=4",
    "teacher.max_iterations=3",
    "teacher.drop_unconverged=false",
    "loss.variants=[none]",
    "learner.epochs=2",
    "learner.batch_size=16",
    "learner.progress=false",
    "learner.logger=none",
    "admm.max_iterations=1",
    "evaluation.num_initial_conditions=3",
    "evaluation.conditions=[undisturbed, sensor_noise]",
    "evaluation.sensor_noise_zeta=0.2",
]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("render") / "run"
    run_recipe(ROOT / "recipes" / "quick.yaml", run_dir=run_dir, overrides=TINY, progress=False)
    return run_dir


def test_render_writes_the_gif_of_the_evaluated_rollout(run, capsys):
    argv = ["render", str(run), "--variant", "none", "--condition", "sensor_noise"]
    assert main([*argv, "--start", "2", "--stride", "5", "--width", "96", "--height", "72"]) == 0
    gif = run / "videos" / "none_sensor_noise_start2.gif"
    printed = capsys.readouterr().out
    assert str(gif) in printed and "4 frames" in printed  # t = 0, 5, 10 and the last, 12
    im = Image.open(gif)
    assert (im.n_frames, im.size) == (4, (2 * 96 + 2, 72))
    assert im.info["duration"] == 50  # 5 steps x 0.01 s, real time
    # the rendered rollouts are the evaluation's (same starts, seeds and noise draws)
    ev = torch.load(run / "evaluation.pt", weights_only=False)
    from torchrl_veronica.run.render import render_rollout

    made = render_rollout(run, variant="none", condition="sensor_noise", start=2, stride=12)
    assert made["task_error"]["none"] == pytest.approx(
        float(ev["rollouts"]["sensor_noise"]["none"]["task_error"][2]), rel=1e-9
    )
    assert made["task_error"]["baseline"] == pytest.approx(
        float(ev["baseline"]["task_error"][2]), rel=1e-9
    )
    assert made["task_error"]["none"] != pytest.approx(
        float(ev["rollouts"]["undisturbed"]["none"]["task_error"][2]), rel=1e-6
    )
    # linked from report.md, and still after the report is rebuilt
    link = "[none_sensor_noise_start2](videos/none_sensor_noise_start2.gif)"
    assert link in (run / "report.md").read_text()
    assert main(["report", str(run)]) == 0
    text = (run / "report.md").read_text()
    assert link in text and text.count("## Rollout videos") == 1


def test_frames_show_the_given_poses(run):
    from torchrl_veronica.config import load_config
    from torchrl_veronica.evaluation.render import render_frames
    from torchrl_veronica.run import make_task

    task = make_task(load_config(run / "config.yaml"))
    init = task.sample(2, generator=torch.Generator().manual_seed(0))["state"]
    a = init[0].expand(3, -1)
    b = init[1].expand(3, -1)
    same = np.asarray(render_frames(task, [("x", a), ("x", a)], width=64, height=48)[0])
    assert np.array_equal(same[:, :64], same[:, 66:])  # one pose, two identical panels
    diff = np.asarray(render_frames(task, [("x", a), ("x", b)], width=64, height=48)[0])
    assert (diff[:, 66:] != diff[:, :64]).any(axis=-1).mean() > 0.01  # another pose
    assert (same[:, :64] != 255).any(axis=-1).mean() > 0.02  # the arm is in the picture


def test_render_errors(run, tmp_path, capsys):
    assert main(["render", str(tmp_path)]) == 2
    assert "not a run folder" in capsys.readouterr().err
    assert main(["render", str(run), "--variant", "stackelberg"]) == 2
    assert "['none']" in capsys.readouterr().err
    assert main(["render", str(run), "--start", "3"]) == 2
    assert "[0, 3)" in capsys.readouterr().err
    assert main(["render", str(run), "--condition", "windy"]) == 2
    assert "windy" in capsys.readouterr().err


def test_pick_and_place_frames_show_the_held_object():
    from torchrl_veronica.evaluation.render import render_frames
    from torchrl_veronica.tasks import make_task

    task = make_task("kuka_pick_place")
    s = task.sample(1, generator=torch.Generator().manual_seed(0))["state"][0]
    free, held = s.clone(), s.clone()
    free[-1], held[-1] = 0.0, 1.0
    img = np.asarray(
        render_frames(task, [("x", free.expand(2, -1)), ("x", held.expand(2, -1))], width=96)[0]
    )
    # same pose and camera: the panels differ only where the held object is drawn
    changed = (img[:, 98:] != img[:, :96]).any(axis=-1)
    assert changed.sum() > 30
    rows, cols = np.nonzero(changed)
    assert np.ptp(rows) < 40 and np.ptp(cols) < 40  # one compact object, not another pose


def test_hopper_frames_show_the_ground_and_the_target_from_the_side():
    from torchrl_veronica.evaluation.render import render_frames
    from torchrl_veronica.tasks import make_task

    task = make_task("hopper_hop")
    init = task.sample(1, generator=torch.Generator().manual_seed(0))
    goal = init["goal"][0]
    torch.testing.assert_close(
        task.goal_position(goal.unsqueeze(0)), torch.tensor([[float(goal), 0.0, 0.0]])
    )
    states = init["state"][0].expand(2, -1)
    img = np.asarray(render_frames(task, [("x", states)], goal=goal, width=160, height=120)[0])
    red = (img[..., 0] > 150) & (img[..., 1] < 80) & (img[..., 2] < 80)
    assert red.sum() > 3  # the target marker
    rows, cols = np.nonzero(red)
    # on the ground, ahead of the hopper (+x is to the right in the side view, yaw 0)
    grey = (np.ptp(img.astype(int), axis=-1) < 12) & (img.astype(int).sum(-1) < 600)
    grey[:16], grey[-16:] = False, False  # the labels' text
    assert cols.mean() > np.nonzero(grey)[1].mean()  # the grey links are left of the target
    assert rows.mean() > img.shape[0] / 2  # on the ground, below the camera's horizon
    # the ground plane's blue checker, below the camera's horizon only
    blue = img[..., 2].astype(int) > img[..., 0].astype(int) + 30
    assert blue[img.shape[0] // 2 :].mean() > 0.1 and blue[: img.shape[0] // 10].mean() < 0.01
