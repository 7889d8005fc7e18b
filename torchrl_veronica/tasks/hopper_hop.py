"""``hopper_hop``: the planar single-leg hopper hops forward to a target (paper Sec. 4).

From a perturbed standing state the hopper must hop forward (crouch, push off, fly, land on heel
and toe) and stand still at a target distance at the end of the horizon. The dynamics are the
soft-contact :class:`~torchrl_veronica.systems.PlanarHopper`; the evaluation simulator is PyBullet
with rigid contacts (the model gap under which the paper's open-loop TO baseline "performs
poorly").
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from .._utils import check_positive
from ..systems import PlanarHopper
from .registry import register
from .task import BulletInfo, Task, as_box, uniform_box

#: Designed hop (the DDP warm start): crouch until ``t_crouch`` towards ``(q_hip, q_knee) =
#: crouch``, then ``push`` torques (N m) for ``t_push`` s, then the ``flight`` posture until the
#: feet have been clear of the ground for 4 steps and touch it again, then the standing posture;
#: joint PD ``k_p = 40`` N m/rad, ``k_d = 0.5`` N m s/rad around the standing holding torques
#: (the largest gains the 10 ms control period keeps stable for the light leg in flight). The
#: numbers came from a cross-entropy search on the nominal problem (target 0.3 m, the task cost):
#: a 0.12 s flight landing 0.25 m ahead.
DESIGNED_HOP = {
    "t_crouch": 0.146,
    "crouch": (0.59, -0.703),
    "t_push": 0.041,
    "push": (3.97, 24.46),
    "flight": (0.421, -0.461),
    "kp": 40.0,
    "kd": 0.5,
}


class HopperHopTask(Task):
    """Hop forward to a target: ``x = [x, z, θ, q_hip, q_knee, ẋ, ż, θ̇, q̇_hip, q̇_knee]`` (10),
    ``u = [τ_hip, τ_knee]`` (2, ±60 N m), goal = the target base position ``x*`` (m, 1);
    policy input ``state ⊕ goal`` (11). ``x_goal`` = the standing rest state at ``x*``.

    Task error (m): ``|x_T − x*|``, the distance of the final base from the target.
    :meth:`upright` says whether a state is still standing (not fallen over); :meth:`reached`
    whether it stands within :attr:`target_tolerance` of the target (the hop succeeded: a
    hopper that stands where it started is upright but has not hopped).
    """

    #: Largest final distance (m) from the target of a successful hop (``reached``): a fifth of
    #: the shortest hop (``distance`` starts at 0.15 m); the DDP's own hops end 0.039 m away at
    #: the median (100 held-out starts).
    target_tolerance: float = 0.05

    #: Height (m) above the ground beyond which a contact point is open (:meth:`gait_metrics`):
    #: clear of the soft model's rest penetration and of PyBullet's contact margin.
    flight_clearance: float = 2e-3

    #: Fewest consecutive airborne states (both contacts open) that make a flight phase.
    flight_steps: int = 2

    def __init__(
        self,
        *,
        rest_state: torch.Tensor,
        rest_controls: torch.Tensor,
        joint_box,
        pitch_box,
        x_box,
        velocity_box,
        distance_box,
        **kw,
    ) -> None:
        super().__init__(**kw)
        self.rest_state = rest_state.detach().double()
        self.rest_controls = rest_controls.detach().double()
        self.joint_box = as_box("initial joint offset", *joint_box, 2)
        self.pitch_box = as_box("initial pitch offset", *pitch_box, 1)
        self.x_box = as_box("initial base x", *x_box, 1)
        self.velocity_box = as_box("initial velocity", *velocity_box, 5)
        self.distance_box = as_box("hop distance", *distance_box, 1)
        self._rest_lowest_gap = float(self.dynamics.contact_gaps(self.rest_state).min())

    # ------------------------------------------------------------------ sampling
    def _sample(self, n, generator):
        """Rest posture + uniform offsets of the joints, pitch and velocities, base x uniform;
        the base height puts the lowest of heel/toe at its rest penetration (standing on it)."""
        state = self.rest_state.expand(n, 10).clone()
        state[:, 3:5] += uniform_box(n, *self.joint_box, generator)
        state[:, 2:3] += uniform_box(n, *self.pitch_box, generator)
        state[:, 0:1] = uniform_box(n, *self.x_box, generator)
        state[:, 5:] = uniform_box(n, *self.velocity_box, generator)
        gaps = self.dynamics.contact_gaps(state)  # float64 kinematics, whatever the model dtype
        state[:, 1] -= gaps.min(-1).values - self._rest_lowest_gap
        goal = state[:, 0:1] + uniform_box(n, *self.distance_box, generator)
        return state, goal

    def goal_layout(self) -> list[dict[str, str]]:
        """The target base position ``x*`` (m)."""
        return [{"name": "x_target", "kind": "goal", "unit": "m", "joint": "slide_x"}]

    def goal_state(self, goal: torch.Tensor) -> torch.Tensor:
        if goal.shape[-1] != 1:
            raise ValueError(f"hopper goal must have last dim 1, got shape {tuple(goal.shape)}")
        rest = self.rest_state.to(goal).expand(*goal.shape[:-1], 10)
        return torch.cat([goal, rest[..., 1:]], -1)

    def goal_position(self, goal: torch.Tensor) -> torch.Tensor:
        """``[..., 3]``: the target on the ground, ``(x*, 0, 0)`` (where renders mark it)."""
        if goal.shape[-1] != 1:
            raise ValueError(f"hopper goal must have last dim 1, got shape {tuple(goal.shape)}")
        return torch.cat([goal, torch.zeros_like(goal).expand(*goal.shape[:-1], 2)], -1)

    def task_error(self, state: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        self._check(state, goal)
        return (state[..., 0] - goal.to(state)[..., 0]).abs()

    def upright(self, state: torch.Tensor) -> torch.Tensor:
        """``bool [...]``: standing, i.e. torso pitch within ±0.5 rad and the base above 0.5 m
        (the standing base is at 0.735 m; a fallen hopper lies far lower or tilted)."""
        return (state[..., 2].abs() < 0.5) & (state[..., 1] > 0.5)

    def reached(self, state: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """``bool [...]``: the hop succeeded, i.e. :meth:`upright` and the base within
        :attr:`target_tolerance` (m) of the target ``x*``."""
        return self.upright(state) & (self.task_error(state, goal) <= self.target_tolerance)

    # ------------------------------------------------------------------ gait
    def gait_metrics(self, states: torch.Tensor, goal: torch.Tensor) -> dict[str, torch.Tensor]:
        """Gait of rollouts ``states [B, T+1, 10]`` towards targets ``goal [B, 1]``, each ``[B]``.

        A flight phase is a run of at least :attr:`flight_steps` consecutive :meth:`upright`
        states with both heel and toe more than :attr:`flight_clearance` (m) above the ground
        (``contact_gaps``, the same geometry for the torch model's and PyBullet's states); a
        fallen hopper lying on its torso with the foot in the air is not flying.

        Returns ``flight_phases`` (their number), ``apex_height`` (m: the highest clearance of
        the lower of heel and toe during a flight phase, 0 without one), ``forward_distance``
        (m: ``x_T − x_0`` of the base) and ``hopped`` (1.0 where the rollout has a flight phase
        and ends :meth:`reached`: upright within :attr:`target_tolerance` of the target).
        """
        if states.ndim != 3 or states.shape[-1] != 10:
            raise ValueError(f"states must have shape [B, T+1, 10], got {tuple(states.shape)}")
        clearance = self.dynamics.contact_gaps(states.to(self.dtype)).double().amin(-1)
        air = (clearance > self.flight_clearance) & self.upright(states)  # [B, T+1]
        n = self.flight_steps
        # runs of >= n airborne states: windows of n airborne states, and the runs they form
        win = air.unfold(1, n, 1).all(-1) if air.shape[1] >= n else air[:, :0]
        starts = win & ~torch.nn.functional.pad(win, (1, 0))[:, :-1]
        in_flight = torch.zeros_like(air)
        for k in range(n):  # n is small (2): the states covered by some window
            in_flight[:, k : k + win.shape[1]] |= win
        phases = starts.sum(1).double()
        apex = torch.where(in_flight, clearance, torch.zeros_like(clearance)).amax(1)
        final = states[:, -1]
        return {
            "flight_phases": phases,
            "apex_height": apex.clamp(min=0.0),
            "forward_distance": (states[:, -1, 0] - states[:, 0, 0]).double(),
            "hopped": ((phases >= 1) & self.reached(final, goal.to(final))).double(),
        }

    # ------------------------------------------------------------------ warm start
    def initial_actions(
        self, state: torch.Tensor, goal_state: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The designed hop (:data:`DESIGNED_HOP`) rolled out on the model: ``U [B, T, 2]``.

        Only an initial guess for :class:`~torchrl_veronica.teacher.BoxDDP`
        (``warm_start=task.initial_actions``); ``goal_state`` is not used (one hop for every
        target: the DDP adapts its length).
        """
        state = torch.as_tensor(state).to(self.dtype)
        if state.ndim != 2 or state.shape[-1] != 10:
            raise ValueError(f"state must have shape [B, 10], got {tuple(state.shape)}")
        controller = DesignedHopController(self)
        x, us = state, []
        with torch.no_grad():
            for _ in range(self.horizon):
                us.append(controller.control(x))
                x = self.dynamics.step(x, us[-1])
        return torch.stack(us, 1)


class DesignedHopController:
    """The designed hop (:data:`DESIGNED_HOP`) as a batched feedback law, one step per call.

    Joint PD around the phase's reference posture (crouch until ``t_crouch``, then the flight
    posture until the feet have been clear of the ground for 4 steps and touch it again, then
    the standing posture), with the ``push`` torques for ``t_push`` s after ``t_crouch``; the
    phase of each hop follows its own contact gaps. :meth:`HopperHopTask.initial_actions` rolls
    it out on the model (the DDP warm start); ``scripts/hopper_expert_robustness.py`` runs it
    in PyBullet for scale. :meth:`control` maps ``x [B, 10]`` → ``u [B, 2]`` (clipped to the
    limits); called on a TensorDict it is a policy.
    """

    def __init__(self, task: HopperHopTask) -> None:
        self.task = task
        self.t = 0
        self.airborne: torch.Tensor | None = None
        self.landed: torch.Tensor | None = None

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        """As a policy: reads ``"state"``, writes ``"action"``."""
        state = tensordict.get("state")
        return tensordict.set("action", self.control(state).to(state))

    def control(self, x: torch.Tensor) -> torch.Tensor:
        """``u [B, 2]`` for the states ``x [B, 10]`` of this call's step."""
        task, p = self.task, DESIGNED_HOP
        x = x.to(task.dtype)
        n = x.shape[0]
        if self.airborne is None:
            self.airborne = torch.zeros(n, dtype=torch.long, device=x.device)
            self.landed = torch.zeros(n, dtype=torch.bool, device=x.device)
        time, self.t = self.t * task.dt, self.t + 1
        air = (task.dynamics.contact_gaps(x) > 0.01).all(-1)
        self.airborne = self.airborne + air.long()
        self.landed = self.landed | ((self.airborne > 3) & ~air)
        stand = task.rest_state[3:5].to(x)
        if time < p["t_crouch"]:
            ref = torch.tensor(p["crouch"]).to(x).expand(n, 2)
        else:
            ref = torch.where(self.landed.unsqueeze(-1), stand, torch.tensor(p["flight"]).to(x))
        u = task.rest_controls.to(x) + p["kp"] * (ref - x[:, 3:5]) - p["kd"] * x[:, 8:10]
        if p["t_crouch"] <= time < p["t_crouch"] + p["t_push"]:
            u = torch.tensor(p["push"]).to(x).expand(n, 2)
        return torch.maximum(torch.minimum(u, task.control_high.to(x)), task.control_low.to(x))


@register("hopper_hop")
def hopper_hop(
    *,
    horizon: int = 80,
    dt: float = 0.01,
    substeps: int = 4,
    torque_limit: float = 60.0,
    Q=(2.0, 1.0, 5.0, 0.5, 0.5, 0.01, 0.01, 0.05, 0.01, 0.01),
    R=1e-2,
    Qf=(500.0, 500.0, 200.0, 20.0, 20.0, 10.0, 10.0, 10.0, 1.0, 1.0),
    distance=(0.15, 0.35),
    joint_offset=0.05,
    pitch_offset=0.03,
    x_offset=0.02,
    velocity=0.05,
) -> HopperHopTask:
    """Planar hopper hop, ``T = 80`` steps of ``dt = 0.01`` s (0.8 s; 4 contact sub-steps each).

    Initial states: the standing rest posture (``q_hip = 0.4``, ``q_knee = -0.4``, foot flat)
    with uniform offsets ``±joint_offset = ±0.05`` rad on hip and knee, ``±pitch_offset =
    ±0.03`` rad on the pitch, base ``x`` in ``±x_offset = ±0.02`` m, every velocity in
    ``±velocity = ±0.05`` (m/s, rad/s), the base lowered or raised so that the lower of heel and
    toe stands at its rest penetration. Target ``x* = x_0 + d`` with ``d`` uniform in
    ``distance = [0.15, 0.35]`` m.

    Cost (state order ``[x, z, θ, q_hip, q_knee, ẋ, ż, θ̇, q̇_hip, q̇_knee]``, ``x̂ = x −
    x_goal`` with ``x_goal`` the rest state at ``x*``): ``Q = diag(2, 1, 5, 0.5, 0.5, 0.01,
    0.01, 0.05, 0.01, 0.01)``, ``R = 1e-2·I`` (N m), ``Qf = diag(500, 500, 200, 20, 20, 10,
    10, 10, 1, 1)``: be at the target, standing still, at the end; the small running weights
    leave the crouch and the flight cheap. ``R = 1e-2`` rather than a nearly free ``1e-4``: with
    ``1e-4`` the DDP finds knife-edge hops (feedback gains up to ~3e3 N m per unit, its own
    local policy ``U + K (x − X)`` upright on only 28 % of 32 starts under ζ = 0.003 transition
    noise in the torch model, 19 % in PyBullet); with ``1e-2`` that local policy stays upright on
    all 32 in both, so the demonstrations are hops a feedback policy can reproduce
    (``docs/reproduction.md`` §11). Warm start: the designed hop
    (:meth:`HopperHopTask.initial_actions`).
    """
    dyn = PlanarHopper(check_positive("dt", dt), substeps=substeps, torque_limit=torque_limit).to(
        torch.get_default_dtype()
    )
    rest, u_rest = dyn.rest_state()
    bullet = BulletInfo(
        model=dyn.model,
        urdf_path=dyn.urdf_path,
        joint_indices=tuple(dyn.joint_indices),
        actuated=tuple(dyn.actuated_joints),
        ground_friction=dyn.contact.friction,
        substeps=dyn.substeps,
    )
    j, pt, xo, v = (check_positive(n, val) for n, val in (
        ("joint_offset", joint_offset), ("pitch_offset", pitch_offset),
        ("x_offset", x_offset), ("velocity", velocity),
    ))  # fmt: skip
    return HopperHopTask(
        name="hopper_hop",
        dynamics=dyn,
        horizon=horizon,
        Q=Q,
        R=R,
        Qf=Qf,
        goal_dim=1,
        bullet=bullet,
        rest_state=rest,
        rest_controls=u_rest,
        joint_box=(-j, j),
        pitch_box=(-pt, pt),
        x_box=(-xo, xo),
        velocity_box=(-v, v),
        distance_box=tuple(float(d) for d in distance),
        description=hopper_hop.__doc__,
    )
