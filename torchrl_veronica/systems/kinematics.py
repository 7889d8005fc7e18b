"""Forward kinematics of a :class:`~.kinematic_tree.KinematicTree` on component-major
``q [nq, N]``: each body's pose in its parent's frame and in the world frame."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from .spatial import mm, mv

if TYPE_CHECKING:
    from .kinematic_tree import KinematicTree


def joint_transforms(
    tree: KinematicTree, q: torch.Tensor, prm: dict
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Per body ``(R_i [3, 3, N], p_i [3, N])``: pose of body ``i`` in its parent's frame."""
    rots, poss = [], []
    for i in range(tree.nq):
        qi = q[i]
        if tree.revolute[i]:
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
    tree: KinematicTree, q: torch.Tensor, prm: dict
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    rots, poss = joint_transforms(tree, q, prm)
    wr, wp = [], []
    for i in range(tree.nq):
        par = tree.parents[i]
        if par < 0:
            wr.append(rots[i])
            wp.append(poss[i])
        else:
            wr.append(mm(wr[par], rots[i]))
            wp.append(wp[par] + mv(wr[par], poss[i]))
    return wr, wp
