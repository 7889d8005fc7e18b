"""The frames of ``veronica render`` (:mod:`torchrl_veronica.run.render`): rollouts' states
drawn side by side, and the links to the GIFs in ``report.md``.

Frames are drawn by PyBullet's
TinyRenderer (``getCameraImage`` in a DIRECT client: no display needed) from the robot's URDF,
every ``stride``-th time step, the baseline on the left and the policy on the right with the
goal's end-effector position as a red sphere (and, for pick-and-place, the held object as a
grey cube at the flange while the grasp flag is set; for a task on the ground, the hopper,
pybullet_data's plane with the target on it, seen from the side); Pillow writes the GIF. The
GIF goes to ``RUN/videos/`` and ``report.md`` links every GIF there (:func:`link_videos`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from .._utils import atomic_write

__all__ = ["link_videos", "render_frames"]

VIDEO_SECTION = "## Rollout videos"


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
        if info.ground_friction is not None:  # the hopper: the ground it hops on
            import pybullet_data

            plane = os.path.join(pybullet_data.getDataPath(), "plane.urdf")
            pb.loadURDF(plane, useFixedBase=True, physicsClientId=self.cid)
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
    """Where the goal is drawn: the end-effector position of the goal (reaching tasks), the
    task's ``goal_position`` (the hopper's target on the ground), else ``None``."""
    where = getattr(task, "goal_position", None) or getattr(task, "end_effector", None)
    if where is None:
        return None
    return where(goal.to(torch.float64).unsqueeze(0))[0].tolist()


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
        if yaw is None:  # planar arms (joints 2, 4, 6), the cart-pole and the hopper: x-z plane
            planar = len(scene.joints) <= 3 or task.bullet.ground_friction is not None
            yaw = 0.0 if planar else 30.0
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
