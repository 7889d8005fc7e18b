"""Animated GIF of a PyBullet rollout: the TO baseline beside a policy (``veronica render``).

The rollouts are the evaluation's own: every held-out start is rolled out together exactly as
:func:`~torchrl_veronica.collectors.evaluate_policies` does (same starts, same seeds, same
disturbance draws), the TO baseline with its DDP feedback gains in the undisturbed simulator and
the policy under the chosen condition, and start ``I`` is shown. Frames are drawn by PyBullet's
TinyRenderer (``getCameraImage`` in a DIRECT client: no display needed) from the robot's URDF,
every ``stride``-th time step, the baseline on the left and the policy on the right with the
goal's end-effector position as a red sphere (and, for pick-and-place, the held object as a
grey cube at the flange while the grasp flag is set); Pillow writes the GIF. The GIF goes to
``RUN/videos/`` and ``report.md`` links every GIF there (:func:`link_videos`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from .._utils import atomic_write

__all__ = ["link_videos", "render_frames", "render_rollout", "rollout_states"]

VIDEO_SECTION = "## Rollout videos"


def rollout_states(run_dir: Path, cfg, task, variant: str, condition: str) -> dict:
    """States ``[B, T+1, nx]`` of the TO baseline and of ``variant`` under ``condition`` on
    every held-out start, with their task errors ``[B]`` (the evaluation's rollouts)."""
    from ..collectors import (
        OpenLoopPolicy,
        TrackingPolicy,
        make_condition_env,
        rollout,
        rollout_metrics,
        solve_baseline,
    )
    from ..keys import ACTION, FEEDBACK_GAIN, STATE
    from ..learner import derive_seed
    from ..pipeline import load_policies

    ev = cfg.evaluation.resolved()  # the split's starts, as the evaluation drew them
    policies = load_policies(run_dir, cfg, task)
    initial = task.sample(
        ev.num_initial_conditions, generator=torch.Generator().manual_seed(ev.seed)
    )
    base_path = run_dir / "checkpoints" / "baseline.pt"
    if base_path.is_file():
        from ..pipeline import load_baseline

        baseline = load_baseline(base_path)
    else:
        torch.manual_seed(derive_seed(ev.seed, "baseline_solve"))
        baseline = solve_baseline(task, initial, cfg.teacher)
    out = {}
    for name, cond in (("baseline", "undisturbed"), (variant, condition)):
        env = make_condition_env(task, ev.num_initial_conditions, cond, ev)
        try:
            if name == "baseline":
                torch.manual_seed(derive_seed(ev.seed, "baseline"))
                if FEEDBACK_GAIN in baseline.keys():
                    pi = TrackingPolicy(
                        baseline.get(ACTION), baseline.get(STATE), baseline.get(FEEDBACK_GAIN),
                        task.control_low, task.control_high,
                    )  # fmt: skip
                else:
                    pi = OpenLoopPolicy(baseline.get(ACTION))
            else:
                torch.manual_seed(derive_seed(ev.seed, cond))
                pi = policies[variant].eval()
            m = rollout_metrics(task, rollout(env, pi, initial, task.horizon))
        finally:
            env.close()
        out[name] = {"states": m["states"], "task_error": m["task_error"]}
    out["goal"] = initial.get("goal")
    return out


class _Scene:
    """One robot in a PyBullet DIRECT client, posed from states and drawn by the TinyRenderer."""

    def __init__(self, task) -> None:
        import pybullet as pb

        self.pb, self.task = pb, task
        info = task.bullet
        self.cid = pb.connect(pb.DIRECT)
        self.body = pb.loadURDF(info.urdf_path, useFixedBase=True, physicsClientId=self.cid)
        for j, q in info.locked_positions.items():
            pb.resetJointState(self.body, int(j), float(q), physicsClientId=self.cid)
        self.joints = [int(j) for j in info.joint_indices]
        n = pb.getNumJoints(self.body, physicsClientId=self.cid)
        self.links = range(-1, n)
        self.marker = None
        # pick-and-place: a grey cube at the flange while the grasp flag is set
        self.flag, self.payload, self.flange = info.flag_index, None, None
        names = [
            pb.getJointInfo(self.body, j, physicsClientId=self.cid)[12].decode() for j in range(n)
        ]
        if self.flag is not None and getattr(task, "ee_link", None) in names:
            self.flange = names.index(task.ee_link)
            shape = pb.createVisualShape(
                pb.GEOM_BOX, halfExtents=[0.05] * 3, rgbaColor=[0.4, 0.4, 0.4, 1],
                physicsClientId=self.cid,
            )  # fmt: skip
            self.payload = pb.createMultiBody(
                baseMass=0, baseVisualShapeIndex=shape, physicsClientId=self.cid
            )

    def pose(self, state: torch.Tensor) -> None:
        pb = self.pb
        for i, j in enumerate(self.joints):
            pb.resetJointState(self.body, j, float(state[i]), physicsClientId=self.cid)
        if self.payload is not None:
            held = float(state[self.flag]) > 0.5
            where = pb.getLinkState(self.body, self.flange, physicsClientId=self.cid)[4]
            pb.resetBasePositionAndOrientation(
                self.payload, where if held else [0, 0, -100], [0, 0, 0, 1],
                physicsClientId=self.cid,
            )  # fmt: skip

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        boxes = np.array(
            [self.pb.getAABB(self.body, k, physicsClientId=self.cid) for k in self.links]
        )
        return boxes[:, 0].min(0), boxes[:, 1].max(0)

    def place_goal(self, position) -> None:
        pb = self.pb
        if self.marker is None:
            shape = pb.createVisualShape(
                pb.GEOM_SPHERE, radius=0.03, rgbaColor=[0.9, 0.1, 0.1, 1], physicsClientId=self.cid
            )
            self.marker = pb.createMultiBody(
                baseMass=0, baseVisualShapeIndex=shape, physicsClientId=self.cid
            )
        pb.resetBasePositionAndOrientation(
            self.marker, [float(p) for p in position], [0, 0, 0, 1], physicsClientId=self.cid
        )

    def image(self, view, proj, width: int, height: int) -> np.ndarray:
        pb = self.pb
        w, h, rgba, _, _ = pb.getCameraImage(
            width, height, view, proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=self.cid
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[..., :3]

    def close(self) -> None:
        self.pb.disconnect(physicsClientId=self.cid)


def _goal_position(task, goal: torch.Tensor):
    """End-effector position of the goal (reaching tasks), else ``None``."""
    ee = getattr(task, "end_effector", None)
    if ee is None:
        return None
    return ee(goal.to(torch.float64).unsqueeze(0))[0].tolist()


def render_frames(
    task,
    trajectories: list[tuple[str, torch.Tensor]],
    *,
    goal: torch.Tensor | None = None,
    stride: int = 5,
    width: int = 240,
    height: int = 180,
    yaw: float | None = None,
) -> list:
    """PIL images: the ``(label, states [T+1, nx])`` trajectories side by side, every
    ``stride``-th step (and the last), one fixed camera framing every pose shown."""
    from PIL import Image, ImageDraw

    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    steps = trajectories[0][1].shape[0]
    times = sorted({*range(0, steps, stride), steps - 1})
    scene = _Scene(task)
    try:
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for _, states in trajectories:
            for t in times:
                scene.pose(states[t])
                a, b = scene.bounds()
                lo, hi = np.minimum(lo, a), np.maximum(hi, b)
        where = None if goal is None else _goal_position(task, goal)
        if where is not None:
            scene.place_goal(where)
            lo, hi = np.minimum(lo, where), np.maximum(hi, where)
        pb = scene.pb
        if yaw is None:  # planar arms (joints 2, 4, 6) and the cart-pole move in the x-z plane
            yaw = 0.0 if len(scene.joints) <= 3 else 30.0
        view = pb.computeViewMatrixFromYawPitchRoll(
            ((lo + hi) / 2).tolist(), 1.3 * float((hi - lo).max()) + 0.3, yaw, -15.0, 0.0, 2
        )
        proj = pb.computeProjectionMatrixFOV(50.0, width / height, 0.05, 50.0)
        frames = []
        for t in times:
            panels = []
            for label, states in trajectories:
                scene.pose(states[t])
                img = Image.fromarray(scene.image(view, proj, width, height))
                draw = ImageDraw.Draw(img)
                draw.text((5, 4), label, fill=(0, 0, 0))
                draw.text((5, height - 14), f"t = {t * task.dt:.2f} s", fill=(0, 0, 0))
                panels.append(img)
            frame = Image.new("RGB", (width * len(panels) + 2 * (len(panels) - 1), height), "gray")
            for k, img in enumerate(panels):
                frame.paste(img, (k * (width + 2), 0))
            frames.append(frame)
    finally:
        scene.close()
    return frames


def render_rollout(
    run_dir: str | os.PathLike,
    *,
    variant: str | None = None,
    condition: str = "undisturbed",
    start: int = 0,
    out: str | os.PathLike | None = None,
    stride: int = 5,
    width: int = 240,
    height: int = 180,
) -> dict:
    """Write the GIF of start ``start``: TO baseline (left) beside ``variant`` under
    ``condition`` (right); link it from ``report.md``. Returns ``{"path", "frames",
    "task_error": {"baseline", variant}}``.

    A multi-seed run is rendered from its first seed (the GIF still goes to ``RUN/videos/``).
    ``variant`` defaults to VERONICA-SAR when trained, else the recipe's last variant.

    Raises:
        FileNotFoundError: not a trained run folder. ValueError: unknown variant or condition,
            ``start`` outside the held-out starts, ``stride < 1``.
    """
    from ..config import CONDITIONS, VARIANT_LABELS, load_config
    from ..pipeline import _make_task

    run_dir = Path(run_dir)
    if not (run_dir / "config.yaml").is_file():
        raise FileNotFoundError(f"{str(run_dir)!r} is not a run folder (no config.yaml)")
    cfg = load_config(run_dir / "config.yaml")
    source = run_dir
    if cfg.seeds:
        source = run_dir / f"seed{cfg.seeds[0]}"
        cfg = load_config(source / "config.yaml")
    variants = list(cfg.loss.variants)
    if variant is None:
        variant = "stackelberg" if "stackelberg" in variants else variants[-1]
    if variant not in variants:
        raise ValueError(f"--variant must be one of the run's variants {variants}, got {variant!r}")
    if condition not in CONDITIONS:
        raise ValueError(f"--condition must be one of {list(CONDITIONS)}, got {condition!r}")
    n = cfg.evaluation.num_initial_conditions
    if not 0 <= start < n:
        raise ValueError(f"--start must be in [0, {n}) (the held-out starts), got {start}")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    task = _make_task(cfg)
    roll = rollout_states(source, cfg, task, variant, condition)
    label = VARIANT_LABELS.get(variant, variant)
    frames = render_frames(
        task,
        [
            ("TO baseline (undisturbed)", roll["baseline"]["states"][start]),
            (f"{label} ({condition})", roll[variant]["states"][start]),
        ],
        goal=roll["goal"][start],
        stride=stride,
        width=width,
        height=height,
    )
    if out is None:
        out = run_dir / "videos" / f"{variant}_{condition}_start{start}.gif"
    out = Path(out)
    duration = max(20, round(1000 * task.dt * stride))  # real time (GIF: 10 ms units)

    def save(p: Path) -> None:
        frames[0].save(
            p, format="GIF", save_all=True, append_images=frames[1:], duration=duration, loop=0
        )

    atomic_write(out, save)
    link_videos(run_dir)
    return {
        "path": out,
        "frames": len(frames),
        "task_error": {
            "baseline": float(roll["baseline"]["task_error"][start]),
            variant: float(roll[variant]["task_error"][start]),
        },
    }


def link_videos(run_dir: str | os.PathLike) -> Path | None:
    """(Re)write the "Rollout videos" section of ``RUN/report.md`` listing ``RUN/videos/*.gif``
    (called after every render and every report rebuild)."""
    run_dir = Path(run_dir)
    md = run_dir / "report.md"
    gifs = sorted((run_dir / "videos").glob("*.gif"))
    if not md.is_file() or not gifs:
        return None
    text = md.read_text()
    if VIDEO_SECTION in text:
        text = text[: text.index(VIDEO_SECTION)].rstrip("\n") + "\n"
    lines = ["", VIDEO_SECTION, "", "TO baseline (left) beside the policy (right):", ""]
    lines += [f"* [{g.stem}](videos/{g.name})" for g in gifs]
    new = text + "\n".join(lines) + "\n"
    return atomic_write(md, lambda p: p.write_text(new))
