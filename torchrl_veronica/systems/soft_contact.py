"""Smooth (soft) point contact with a flat ground: normal force and smoothed Coulomb friction.

A contact point at height gap ``φ`` (m, > 0 above the ground) moving with normal velocity
``v_n = φ̇`` and tangential velocity ``v_t`` receives, from the ground, the world force
``(f_t, f_n)`` (the smooth contact model of Mordatch et al. 2012 that the paper's conclusion
proposes, in a Kelvin-Voigt form whose slopes are bounded so that semi-implicit Euler stays
stable at a few ms):

* penetration ``ρ = δ·softplus(−φ/δ)`` (a smooth ``max(0, −φ)``, width ``δ``),
* normal force ``f_n = w·softplus((k ρ − c_n s(ρ) v_n) / w)``, ``w = 0.1 k ρ + F₀``, with the
  damping ramp ``s(ρ) = ρ / (ρ + ρ₀)`` (no damping force before contact, so a falling foot is
  not braked in the air; the smooth clip at 0 means the ground never pulls and ``f_n = k ρ``
  at rest),
* friction ``f_t = −μ f_n tanh(c_t v_t / (μ f_n + 1 N))``: Coulomb's ``|f_t| ≤ μ f_n`` with a
  viscous slope ``|∂f_t/∂v_t| ≤ c_t`` near sliding speed 0, bounded whatever the load (a plain
  ``tanh(v_t / v_s)`` is not): semi-implicit Euler needs ``c h / m ≲ 1.5`` for the foot's
  small effective mass (~0.16 kg tangentially), hence ``c_t = 100`` N s/m at ``h = 2.5`` ms
  (200 gives a step growth factor of 23 at rest). The price: sliding at ~0.1 m/s transmits
  half of ``μ f_n``, where PyBullet's rigid friction sticks.

Every term is smooth in ``(φ, v_n, v_t)``, so the DDP can differentiate through contact
changes; ``φ > 10 δ`` gives forces below ``1e-4·k δ``. Defaults: ``k = 2e4`` N/m (1.2 mm
penetration per contact at rest for the 4.8 kg hopper), ``c_n = 150`` N s/m, ``μ = 0.8``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .._utils import check_positive


@dataclass(frozen=True)
class SoftContact:
    """Parameters of the soft contact law (SI units, per contact point).

    Attributes:
        stiffness: ``k`` (N/m).
        damping: ``c_n`` (N s/m), reached for penetrations ``≫ ρ₀``.
        damping_depth: ``ρ₀`` (m).
        smoothing: ``δ`` (m), the width of the smooth penetration.
        clip_fraction, force_floor: the smooth clip ``f_n ≥ 0`` has the width
            ``w = clip_fraction·k ρ + force_floor`` (N): ``f_n = w softplus(raw / w)``, equal
            to ``k ρ`` within ``1e-4`` relative at rest and below ``force_floor`` in flight.
        friction: Coulomb coefficient ``μ``.
        friction_damping: ``c_t`` (N s/m), the friction slope at zero sliding speed.

    Examples:
        >>> law = SoftContact()
        >>> fn, ft = law.forces(torch.tensor([-0.001, 0.05]), torch.zeros(2), torch.zeros(2))
        >>> round(float(fn[0]), 1), float(fn[1]) < 1e-6, ft.abs().max().item()
        (21.3, True, 0.0)
    """

    stiffness: float = 2.0e4
    damping: float = 150.0
    damping_depth: float = 1.0e-3
    smoothing: float = 5.0e-4
    clip_fraction: float = 0.1
    force_floor: float = 1.0e-12
    friction: float = 0.8
    friction_damping: float = 100.0

    def __post_init__(self) -> None:
        for name in (
            "stiffness",
            "damping_depth",
            "smoothing",
            "clip_fraction",
            "force_floor",
            "friction",
            "friction_damping",
        ):
            check_positive(name, getattr(self, name))
        if not float(self.damping) >= 0.0:
            raise ValueError(f"damping must be >= 0, got {self.damping!r}")

    def penetration(self, gap: torch.Tensor) -> torch.Tensor:
        """Smooth penetration ``ρ = δ softplus(−φ/δ)`` (m)."""
        d = self.smoothing
        return d * torch.nn.functional.softplus(-gap / d)

    def forces(
        self, gap: torch.Tensor, normal_velocity: torch.Tensor, tangential_velocity: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(f_n, f_t)`` for gaps ``φ``, normal velocities ``φ̇`` and tangential ``v_t``."""
        rho = self.penetration(gap)
        ramp = rho / (rho + self.damping_depth)
        elastic = self.stiffness * rho
        raw = elastic - self.damping * ramp * normal_velocity
        width = self.clip_fraction * elastic + self.force_floor
        fn = width * torch.nn.functional.softplus(raw / width)
        cap = self.friction * fn
        ft = -cap * torch.tanh(self.friction_damping * tangential_velocity / (cap + 1.0))
        return fn, ft


__all__ = ["SoftContact"]
