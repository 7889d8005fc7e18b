"""``BulletTaskEnv``: the task in PyBullet (DIRECT), the "real" simulator for evaluation.

One PyBullet client holds ``num_envs`` copies of the robot (collisions disabled, so they never
interact) and advances them with a single ``stepSimulation`` per env step. Each robot is set up
to integrate exactly the model of ``task.dynamics``:

* the URDF is :func:`~torchrl_veronica.systems.write_simulator_urdf` of ``task.bullet.model``:
  locked joints are fixed joints at their locked position (exact), the joint damping is the
  model's (PyBullet applies it as the explicit torque ``-d·q̇``, as the model does), the
  pick-and-place payload is a zero-inertia point-mass link on a fixed joint at the flange;
* URDF inertia from file (``URDF_USE_INERTIA_FROM_FILE``), gravity ``-9.81`` along z,
  ``fixedTimeStep = task.dt``, no sub-steps (PyBullet's semi-implicit Euler);
* default velocity motors disabled, pure torque control;
* link linear/angular damping (PyBullet's default 0.04) set to zero;
* PyBullet's joint-velocity clamp (100 rad/s) lifted;
* the payload's mass is ``payload_mass`` while the grasp flag is 1 and 0 otherwise;
* tasks with ``task.bullet.ground_friction`` (the hopper) get pybullet_data's ``plane.urdf``
  as the ground: the robots' collision shapes touch it (rigid contacts, PyBullet's LCP),
  Coulomb friction ``ground_friction`` on the plane and every robot link, restitution 0; the
  robots stand ``spacing`` apart on a square grid centred on the plane (whose collision box
  spans ±100 m: :func:`ground_grid`) and never touch each other;
* ``task.bullet.substeps`` simulator steps of ``dt / substeps`` per env step, the torques
  re-applied at each (the model's sub-steps).

``mass_offset`` adds to every robot link mass (``-0.25``: the paper's model mismatch, each
link 0.25 kg lighter, as editing the URDF's ``<mass>``: inertias unchanged); an offset that
leaves a link without mass is an error unless ``mass_floor`` floors the masses explicitly
(:func:`~torchrl_veronica.systems.offset_link_masses`); the task's model is left unchanged.
URDF joint limits stay active in the simulator (the model has none), so trajectories that
reach a limit differ from the model.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile

import numpy as np
import pybullet as pb
import torch

from ..systems import PAYLOAD_LINK_NAME, offset_link_masses, write_simulator_urdf
from ..tasks import Task
from .task_env_base import RESET_KEY, TaskEnvBase, batch_size_arg

MIN_LINK_MASS = 1e-3
"""The floor (kg) the simulator applied to every offset link mass, silently, before issue 25;
the recipes whose offset needs it (``hopper``, ``custom_arm``) set ``evaluation.mass_floor`` to
it, so that their results are unchanged and their reports say so."""

GRAVITY = -9.81


#: Half-width (m) of the collision box of pybullet_data's ``plane.urdf`` (200 × 200 m).
GROUND_HALF_WIDTH = 100.0


def ground_grid(n: int, spacing: float, margin: float = 2.0) -> list[tuple[float, float]]:
    """``n`` base positions ``(x, y)`` (m) on a square grid ``spacing`` apart, centred on the
    origin, so that every robot stands on the ground plane (its collision box ends at
    ±:data:`GROUND_HALF_WIDTH`; robots in a row along y left it from the 51st on).

    Raises:
        ValueError: the grid would reach within ``margin`` of the plane's edge.

    Examples:
        >>> ground_grid(4, 2.0)
        [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)]
    """
    side = max(1, math.ceil(math.sqrt(n)))
    half = (side - 1) / 2 * spacing
    if half > GROUND_HALF_WIDTH - margin:
        most = int(((GROUND_HALF_WIDTH - margin) / spacing * 2 + 1) ** 2)
        raise ValueError(
            f"{n} robots {spacing} m apart do not fit on the ground plane (±{GROUND_HALF_WIDTH:g} "
            f"m): at most {most} at this spacing"
        )
    return [((k % side) * spacing - half, (k // side) * spacing - half) for k in range(n)]


class BulletTaskEnv(TaskEnvBase):
    """PyBullet twin of :class:`~torchrl_veronica.envs.TorchTaskEnv` (same keys and specs).

    Args:
        task: the task; ``task.bullet`` says which URDF, joints, locks and payload to use.
        num_envs: number ``B`` of robots simulated side by side (an int, ``[B]`` or
            ``torch.Size([B])``).
        mass_offset: kg added to every robot link mass in the simulator only (paper: -0.25);
            a link must keep a positive mass.
        mass_floor: floor (kg) of the offset masses; ``None`` (default): none, an offset that
            leaves a link at or below 0 kg is a ``ValueError`` naming it.
        dtype: floating dtype of the env's tensors (default: the dynamics' dtype); PyBullet
            itself computes in float64.
        seed: seed of the env's sampler of initial conditions (default: from torch's RNG).
        spacing: distance (m) between neighbouring robot bases (cosmetic; no collisions).

    Examples:
        >>> from torchrl_veronica.tasks import make_task
        >>> env = BulletTaskEnv(make_task("kuka3_reach"), 2, mass_offset=-0.25, seed=0)
        >>> env.rollout(2)["next", "state"].shape
        torch.Size([2, 2, 6])
        >>> env.close()
    """

    def __init__(
        self,
        task: Task,
        num_envs: int | list[int] | torch.Size,
        *,
        mass_offset: float = 0.0,
        mass_floor: float | None = None,
        dtype: torch.dtype | None = None,
        seed: int | None = None,
        spacing: float = 2.0,
    ) -> None:
        try:
            mass_offset = float(mass_offset)
        except (TypeError, ValueError):
            raise ValueError(f"mass_offset must be a number (kg), got {mass_offset!r}") from None
        if not np.isfinite(mass_offset):
            raise ValueError(f"mass_offset must be finite, got {mass_offset!r}")
        self._client = None
        num_envs = batch_size_arg(num_envs, "num_envs")
        super().__init__(task, num_envs, dtype=dtype, device="cpu", seed=seed)
        info = task.bullet
        if mass_offset:  # a link left without mass: refused before PyBullet connects
            offset_link_masses(info.model, mass_offset, mass_floor)
        self.mass_offset = mass_offset
        self.mass_floor = mass_floor
        self._joints = [int(j) for j in info.joint_indices]
        if len(self._joints) * 2 + (info.flag_index is not None) != task.state_dim:
            raise ValueError(
                f"task.bullet has {len(self._joints)} joints but the state has "
                f"{task.state_dim} entries"
            )
        act = range(len(self._joints)) if info.actuated is None else info.actuated
        self._actuated = [self._joints[int(i)] for i in act]
        if len(self._actuated) != task.control_dim:
            raise ValueError(
                f"task.bullet actuates {len(self._actuated)} joints but the control has "
                f"{task.control_dim} entries"
            )
        self._flag_index = info.flag_index
        self._payload = info.payload_mass
        self._substeps = int(info.substeps)
        self._friction = info.ground_friction
        self._spacing = spacing
        self._client = pb.connect(pb.DIRECT)
        tmp = tempfile.mkdtemp(prefix="veronica_bullet_")
        try:
            path = write_simulator_urdf(
                info.model,
                os.path.join(tmp, "robot.urdf"),
                mass_offset=mass_offset,
                mass_floor=mass_floor,
            )
            with open(path) as f:
                self._urdf_text = f.read()
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        self._build_world()

    def _build_world(self) -> None:
        """(Re)create the simulated world: gravity, time step, the ground (contact tasks) and
        the robots, as loaded; the payload bookkeeping as written in the URDF."""
        cid, task = self._client, self.task
        pb.resetSimulation(physicsClientId=cid)
        pb.setGravity(0.0, 0.0, GRAVITY, physicsClientId=cid)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=task.dt / self._substeps, numSubSteps=0, physicsClientId=cid
        )
        self._ground = None
        if self._friction is not None:
            import pybullet_data

            self._ground = pb.loadURDF(
                os.path.join(pybullet_data.getDataPath(), "plane.urdf"), physicsClientId=cid
            )
            pb.changeDynamics(
                self._ground, -1, lateralFriction=float(self._friction), restitution=0.0,
                physicsClientId=cid,
            )  # fmt: skip
        tmp = tempfile.mkdtemp(prefix="veronica_bullet_")
        try:
            urdf = os.path.join(tmp, "robot.urdf")
            with open(urdf, "w") as f:
                f.write(self._urdf_text)
            n = self.batch_size[0]
            if self._friction is not None:
                spots = ground_grid(n, self._spacing)
            else:  # arms: a row along y, as they always stood
                spots = [(0.0, k * self._spacing) for k in range(n)]
            self._bodies = [self._load_robot(urdf, xy) for xy in spots]
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        self._payload_index = None
        if self._payload > 0.0:
            names = self._link_names(self._bodies[0])
            self._payload_index = names.index(PAYLOAD_LINK_NAME)
        # Payload mass currently on (the URDF is written with it on)?
        self._loaded = np.full(self.batch_size[0], self._payload_index is not None)
        self._pristine = True

    def _reset(self, tensordict=None, **kwargs):
        reset = None if tensordict is None else tensordict.get(RESET_KEY, None)
        everyone = reset is None or bool(reset.all())
        if self._friction is not None and everyone and not self._pristine:
            # With contacts, PyBullet keeps contact caches (the solver's warm start) across
            # resetJointState: a rollout would depend on what ran before it in this env. A
            # reset of every robot therefore rebuilds the world (resetSimulation + load, the
            # deterministic path), so each rollout starts as in a fresh env.
            self._build_world()
        out = super()._reset(tensordict, **kwargs)
        self._pristine = False
        return out

    # ------------------------------------------------------------------ setup
    def _link_names(self, body: int) -> list[str]:
        cid = self._client
        n = pb.getNumJoints(body, physicsClientId=cid)
        return [pb.getJointInfo(body, j, physicsClientId=cid)[12].decode() for j in range(n)]

    def _load_robot(self, urdf: str, xy: tuple[float, float]) -> int:
        cid = self._client
        body = pb.loadURDF(
            urdf,
            basePosition=[float(xy[0]), float(xy[1]), 0.0],
            useFixedBase=True,
            flags=pb.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=cid,
        )
        n = pb.getNumJoints(body, physicsClientId=cid)
        kinds = [pb.getJointInfo(body, j, physicsClientId=cid)[2] for j in range(n)]
        movable = [j for j in range(n) if kinds[j] != pb.JOINT_FIXED]
        if sorted(movable) != sorted(self._joints):
            raise ValueError(
                f"the simulator URDF's movable joints {movable} differ from task.bullet's "
                f"joint_indices {self._joints}"
            )
        pb.setJointMotorControlArray(
            body, movable, pb.VELOCITY_CONTROL, forces=[0.0] * len(movable), physicsClientId=cid
        )
        contact = {}
        if self._friction is not None:
            contact = {"lateralFriction": float(self._friction), "restitution": 0.0}
        for link in range(-1, n):
            if self._friction is None:
                pb.setCollisionFilterGroupMask(body, link, 0, 0, physicsClientId=cid)
            pb.changeDynamics(
                body,
                link,
                linearDamping=0.0,
                angularDamping=0.0,
                maxJointVelocity=1e6,
                physicsClientId=cid,
                **contact,
            )
        return body

    def link_masses(self, robot: int = 0) -> list[float]:
        """Masses (kg) of the links of robot ``robot`` as simulated (base first)."""
        body, cid = self._bodies[robot], self._client
        n = pb.getNumJoints(body, physicsClientId=cid)
        return [pb.getDynamicsInfo(body, j, physicsClientId=cid)[0] for j in range(-1, n)]

    # ------------------------------------------------------------------ simulation
    def _sync(self, state: torch.Tensor, rows: torch.Tensor) -> None:
        cid, nq = self._client, len(self._joints)
        x = state.detach().to(torch.float64).cpu().numpy()
        for k in np.flatnonzero(rows.cpu().numpy()):
            body = self._bodies[k]
            for i, j in enumerate(self._joints):
                pb.resetJointState(
                    body, j, float(x[k, i]), float(x[k, nq + i]), physicsClientId=cid
                )
            if self._payload_index is not None:
                loaded = (
                    bool(x[k, self._flag_index] > 0.5) if self._flag_index is not None else True
                )
                if loaded != self._loaded[k]:
                    pb.changeDynamics(
                        body,
                        self._payload_index,
                        mass=self._payload if loaded else 0.0,
                        # PyBullet recomputes the inertia from a default shape on a mass
                        # change unless it is given: keep the point mass inertia-free.
                        localInertiaDiagonal=[0.0, 0.0, 0.0],
                        physicsClientId=cid,
                    )
                    self._loaded[k] = loaded

    def _advance(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        cid, nq = self._client, len(self._joints)
        u = action.detach().to(torch.float64).cpu().numpy()
        forces = [u[k].tolist() for k in range(len(self._bodies))]
        for _ in range(self._substeps):
            for k, body in enumerate(self._bodies):
                pb.setJointMotorControlArray(
                    body, self._actuated, pb.TORQUE_CONTROL, forces=forces[k],
                    physicsClientId=cid,
                )  # fmt: skip
            pb.stepSimulation(physicsClientId=cid)
        out = np.empty((len(self._bodies), 2 * nq))
        for k, body in enumerate(self._bodies):
            js = pb.getJointStates(body, self._joints, physicsClientId=cid)
            out[k, :nq] = [s[0] for s in js]
            out[k, nq:] = [s[1] for s in js]
        nxt = torch.as_tensor(out, dtype=torch.float64)
        if self._flag_index is not None:  # task flags are carried unchanged
            flags = state.detach().to(torch.float64).cpu()[:, 2 * nq :]
            nxt = torch.cat([nxt, flags], dim=-1)
        return nxt

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Disconnect the PyBullet client."""
        if self._client is not None:
            try:
                pb.disconnect(physicsClientId=self._client)
            except pb.error:
                pass
            self._client = None
        super().close(raise_if_closed=raise_if_closed)


__all__ = ["MIN_LINK_MASS", "BulletTaskEnv"]
