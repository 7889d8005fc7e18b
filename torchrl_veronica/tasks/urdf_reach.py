"""``urdf_reach``: reach and hold a goal configuration with any fixed-base arm from a URDF.

Configured entirely by keywords (a recipe's ``task.options``), e.g. the Franka Panda of
pybullet_data as a planar 3-joint arm, fingers locked::

    task:
      name: urdf_reach
      options:
        urdf: franka_panda/panda.urdf    # absolute, relative to the recipe, or in pybullet_data
        ee_link: panda_hand
        active_joints: [panda_joint2, panda_joint4, panda_joint6]
        locked_positions: {panda_joint4: -1.5}   # only for joints not active
        torque_limits: null              # the URDF's effort limits, or one number per joint
        goal: {low: [-0.5, -2.0, 1.0], high: [0.5, -1.0, 2.0]}

``docs/custom_robot.md`` says how to write it, what is checked and what the errors mean.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch

from .._utils import check_positive
from ..systems.urdf_arm import UrdfArm
from .reach_task import ReachTask, bullet_info
from .registry import register


def _diag(pos, vel, n: int) -> torch.Tensor:
    pos = torch.as_tensor(pos, dtype=torch.get_default_dtype()).reshape(-1).expand(n)
    vel = torch.as_tensor(vel, dtype=torch.get_default_dtype()).reshape(-1).expand(n)
    return torch.diag(torch.cat([pos, vel]))


def _per_joint(name: str, value, joints: list[str]) -> list[float]:
    """A scalar, a list of ``len(joints)`` numbers or ``{joint: number}`` as one float per joint."""
    n = len(joints)
    if isinstance(value, Mapping):
        unknown = sorted(set(value) - set(joints))
        if unknown:
            raise ValueError(f"{name}: {unknown} are not active joints; choose from {joints}")
        missing = [j for j in joints if j not in value]
        if missing:
            raise ValueError(f"{name}: give every active joint, missing {missing}")
        value = [value[j] for j in joints]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value] * n
    try:
        out = [float(v) for v in value]
    except (TypeError, ValueError):
        out = []
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise ValueError(
            f"{name} must be a number, {n} numbers (for {joints}) or {{joint: number}}, "
            f"got {value!r}"
        )
    return out


def _box(name: str, spec, centre: list[float], half_width, range_name, joints, lower, upper):
    """``(low, high)`` of a joint-space box: ``spec = {low, high}`` or ``centre ± half_width``;
    checked inside the URDF joint limits."""
    if spec is None:
        half = _per_joint(range_name, half_width, joints)
        if any(h < 0 for h in half):
            raise ValueError(f"{range_name} must be >= 0, got {half_width!r}")
        low = [c - h for c, h in zip(centre, half, strict=True)]
        high = [c + h for c, h in zip(centre, half, strict=True)]
    else:
        if not isinstance(spec, Mapping) or set(spec) != {"low", "high"}:
            raise ValueError(f"{name} must be null or {{low: ..., high: ...}}, got {spec!r}")
        low = _per_joint(f"{name}.low", spec["low"], joints)
        high = _per_joint(f"{name}.high", spec["high"], joints)
    for j, lo, hi, lim_lo, lim_hi in zip(joints, low, high, lower, upper, strict=True):
        if lo > hi:
            raise ValueError(f"{name}: low > high for joint {j!r} ({lo} > {hi})")
        if lo < lim_lo or hi > lim_hi:
            raise ValueError(
                f"{name}: the box [{lo:.4g}, {hi:.4g}] of joint {j!r} leaves its URDF limits "
                f"[{lim_lo:.4g}, {lim_hi:.4g}] rad; move home or shrink the box"
            )
    return low, high


def _check_damping_step(arm: UrdfArm, q_box) -> None:
    """Refuse a ``dt`` at which the explicit joint damping makes the Euler step unstable.

    Semi-implicit Euler (the model's and PyBullet's) with damping ``D`` is stable only for
    ``dt < 2 / λ_max(H(q)⁻¹ D)``; checked at the corners and centre of the start box.
    """
    model = arm.model
    d = model.joint_damping
    if not bool((d > 0).any()):
        return
    low, high = (torch.as_tensor(b, dtype=torch.float64) for b in q_box)
    n = model.nq
    corners = torch.cartesian_prod(*[torch.tensor([0.0, 1.0], dtype=torch.float64)] * n)
    q = torch.cat([low + corners.reshape(-1, n) * (high - low), ((low + high) / 2)[None]])
    H = model.mass_matrix(q)
    lam = torch.linalg.eigvals(torch.linalg.solve(H, torch.diag(d).expand_as(H))).real.max()
    bound = 2.0 / float(lam)
    if arm.dt >= bound:
        raise ValueError(
            f"dt = {arm.dt} s is unstable for {arm.urdf_path}: its joint damping "
            f"{d.tolist()} on joints {model.joint_names} makes the explicit Euler step of the "
            f"model and of PyBullet diverge above dt ≈ {bound:.3g} s (2 / λ_max(H⁻¹ D)); lower "
            "dt or set joint_damping (applied to the simulator too)"
        )


@register("urdf_reach")
def urdf_reach(
    *,
    urdf: str,
    ee_link: str,
    active_joints: Sequence[str] | None = None,
    locked_positions: Mapping[str, float] | None = None,
    torque_limits: Sequence[float] | None = None,
    joint_damping: float | Sequence[float] | None = None,
    horizon: int = 150,
    dt: float = 0.01,
    position_weight=1.0,
    velocity_weight=0.1,
    control_weight=1e-4,
    terminal_position_weight=1e4,
    terminal_velocity_weight=100.0,
    home: Sequence[float] | Mapping[str, float] | None = None,
    position_range=0.5,
    velocity_range=0.2,
    goal_range=0.5,
    start: Mapping | None = None,
    goal: Mapping | None = None,
) -> ReachTask:
    """Reach-and-hold with the arm of ``urdf``: ``x = [q, q̇]``, ``u = τ``, goal ``q_goal``.

    The KUKA reaching tasks' cost, warm start and evaluation (:class:`ReachTask`) on any
    fixed-base serial arm (:class:`~torchrl_veronica.systems.urdf_arm.UrdfArm`: ``urdf``,
    ``ee_link``, ``active_joints``, ``locked_positions``, ``torque_limits``, ``joint_damping``).

    Weights as the KUKA tasks: ``Q = diag(position_weight, velocity_weight)``,
    ``R = control_weight``, ``Qf = diag(terminal_position_weight, terminal_velocity_weight)``
    (a running ``position_weight`` of 100 makes it "reach, then hold", as the recipes do).

    Sampling, per active joint, independent and uniform: initial positions in
    ``home ± position_range`` (or the box ``start: {low, high}``), velocities in
    ``± velocity_range``, goals in ``home ± goal_range`` (or ``goal: {low, high}``). ``home``
    (a list, or ``{joint: angle}``) defaults to the middle of each joint's URDF limits (0 for a
    continuous joint). Every position box must lie inside the URDF limits (PyBullet enforces
    them; the model does not), else ``ValueError`` naming the joint. A ``dt`` at which the
    URDF joint damping makes the Euler step unstable (``dt ≥ 2 / λ_max(H⁻¹ D)``) is refused.
    """
    arm = UrdfArm(
        urdf,
        ee_link=ee_link,
        active_joints=active_joints,
        locked_positions=locked_positions,
        torque_limits=torque_limits,
        joint_damping=joint_damping,
        dt=check_positive("dt", dt),
    )
    model, n = arm.model, arm.model.nq
    joints = list(model.joint_names)
    lower, upper = model.joint_lower.tolist(), model.joint_upper.tolist()
    if home is None:
        limits = zip(lower, upper, strict=True)
        centre = [(lo + hi) / 2 if math.isfinite(hi - lo) else 0.0 for lo, hi in limits]
    else:
        centre = _per_joint("home", home, joints)
    limits = (joints, lower, upper)
    q_box = _box("start", start, centre, position_range, "position_range", *limits)
    goal_box = _box("goal", goal, centre, goal_range, "goal_range", *limits)
    _check_damping_step(arm, q_box)
    vel = _per_joint("velocity_range", velocity_range, joints)
    if any(v < 0 for v in vel):
        raise ValueError(f"velocity_range must be >= 0, got {velocity_range!r}")
    return ReachTask(
        name="urdf_reach",
        dynamics=arm,
        horizon=horizon,
        Q=_diag(position_weight, velocity_weight, n),
        R=control_weight,
        Qf=_diag(terminal_position_weight, terminal_velocity_weight, n),
        goal_dim=n,
        bullet=bullet_info(arm),
        kinematics=model,
        ee_link=arm.ee_link,
        nq=n,
        q_box=q_box,
        qd_box=([-v for v in vel], vel),
        goal_box=goal_box,
        description=f"urdf_reach ({arm.urdf_path}, {joints}, ee {ee_link}): "
        + (urdf_reach.__doc__ or ""),
    )
