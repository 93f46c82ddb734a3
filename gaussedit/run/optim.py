"""Adam with one parameter group per named tensor, and its state in and out of checkpoints (one copy, for every
stage that optimises).

A group's name is the tensor's (``means``, ``log_scales``, ... or a stage's own, e.g. ``color``); checkpoints
store each group's ``exp_avg``, ``exp_avg_sq`` and ``step`` under that name (a stage may prefix it, so two stages'
groups never collide: :mod:`gaussedit.run.checkpoint`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import torch
from torch import Tensor

ADAM_EPS = 1e-15
"""Adam's ε for Gaussian attributes (3DGS's): small enough that the first step moves each entry by exactly lr."""


@dataclass
class LearningRates:
    """Adam learning rates per Gaussian attribute of G_e (the paper's values by default).

    Attributes:
        means: centres.
        scales: log-scales.
        rotations: wxyz quaternions.
        opacity: opacity logits.
        sh_dc: degree-0 SH coefficients.
        sh_rest: higher-order SH coefficients (3DGS uses sh_dc / 20).
    """

    __pydantic_config__ = {"extra": "forbid"}

    means: float = 1e-3
    scales: float = 5e-3
    rotations: float = 1e-3
    opacity: float = 5e-2
    sh_dc: float = 5e-2
    sh_rest: float = 2.5e-3


LR_KEYS = {
    "means": "means",
    "log_scales": "scales",
    "quats": "rotations",
    "opacity_logits": "opacity",
    "sh_dc": "sh_dc",
    "sh_rest": "sh_rest",
}
"""Gaussian field -> its key in a :class:`LearningRates` table (``[edit.lr]``, ``[refine.lr]``)."""


def named_adam(params: Mapping[str, Tensor], rates: Mapping[str, float], *, eps: float = ADAM_EPS) -> torch.optim.Adam:
    """Adam over ``params`` with one group per name in ``rates`` (in that order), each at its own rate."""
    groups = [{"params": [params[name]], "lr": float(lr), "name": name} for name, lr in rates.items()]
    return torch.optim.Adam(groups, lr=0.0, eps=eps)


def adam_state(optimizer: torch.optim.Optimizer, prefix: str = "") -> dict[str, dict[str, Tensor]]:
    """``{prefix + group name: {"exp_avg", "exp_avg_sq", "step"}}``: detached copies of each group's state (groups
    not stepped yet have none and are left out)."""
    out: dict[str, dict[str, Tensor]] = {}
    for group in optimizer.param_groups:
        state = optimizer.state.get(group["params"][0])
        if state:
            out[prefix + group["name"]] = {k: v.detach().clone() for k, v in state.items() if isinstance(v, Tensor)}
    return out


def load_adam_state(
    optimizer: torch.optim.Optimizer, saved: Mapping[str, Mapping[str, Tensor]], prefix: str = ""
) -> None:
    """Give each group of ``optimizer`` the state stored under ``prefix + its name`` (groups without one start
    fresh); the groups' rates stay the optimizer's own."""
    restored = {}
    for index, group in enumerate(optimizer.param_groups):
        state = saved.get(prefix + group["name"])
        if state:
            restored[index] = dict(state)
    optimizer.load_state_dict({"state": restored, "param_groups": optimizer.state_dict()["param_groups"]})
