"""Forward kinematics of a :class:`~torchrl_veronica.systems.RigidBodyModel` on component-major
``q [nq, N]``: each body's pose in its parent's frame and in the world frame."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from .spatial import _mm, _mv

if TYPE_CHECKING:
    from .rigid_body_model import RigidBodyModel


def joint_transforms(
    model: RigidBodyModel, q: torch.Tensor, prm: dict
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Per body ``(R_i [3, 3, N], p_i [3, N])``: pose of body ``i`` in its parent's frame."""
    rots, poss = [], []
    for i in range(model.nq):
        qi = q[i]
        if model._revolute[i]:
            # R0 Rot(a, q) = R0 + sin q (R0 K) + (1 - cos q) (R0 K²)
            rots.append(
                prm["tree_rotation"][i]
                + torch.sin(qi) * prm["tree_rot_skew"][i]
                + (1.0 - torch.cos(qi)) * prm["tree_rot_skew2"][i]
            )
            poss.append(prm["tree_translation"][i])
        else:
            rots.append(prm["tree_rotation"][i])
            poss.append(prm["tree_translation"][i] + qi * prm["tree_rot_axis"][i])
    return rots, poss


def world_poses(
    model: RigidBodyModel, q: torch.Tensor, prm: dict
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    rots, poss = joint_transforms(model, q, prm)
    wr, wp = [], []
    for i in range(model.nq):
        par = model.parents[i]
        if par < 0:
            wr.append(rots[i])
            wp.append(poss[i])
        else:
            wr.append(_mm(wr[par], rots[i]))
            wp.append(wp[par] + _mv(wr[par], poss[i]))
    return wr, wp
