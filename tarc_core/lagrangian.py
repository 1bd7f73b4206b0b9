"""Dual ascent on the query cost for TARC's hard budget constraint (eq. 4).

Eq. 4 updates the multiplier with the constraint violation on the count scale,
``E[sum_t gamma^t q_t] - K / (1 - gamma)``. Multiplying that bracket by (1 - gamma) puts it on the
ratio scale used here, ``ratio - K`` with ``ratio = (1 - gamma) E[sum_t gamma^t q_t]`` in [0, 1]
(see ``tarc_core.smdp.discounted_query_ratio``); the step size absorbs the constant factor:

    lambda <- clip(lambda + lr (ratio - K), 0, max_value).

By Proposition 1 the per-decision cost is c = lambda: the learner reads ``value`` and subtracts it
from every decision's reward (``tarc_core.smdp.penalize``); the environment never sees it.

Soft constraint: do not use this class; keep a fixed cost c (e.g. ``PPOConfig(cost=0.1, budget=None)``).
A fixed c lowers the query rate without targeting a K.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

__all__ = ["DualAscent"]


def _to_float(x) -> float:
    if isinstance(x, torch.Tensor):
        if x.numel() != 1:
            raise ValueError(f"the query ratio must be a scalar, got a tensor of shape {tuple(x.shape)}")
        return float(x.item())
    return float(x)


@dataclass
class DualAscent:
    """Projected dual gradient ascent on lambda for the budget K (eq. 4, ratio scale).

    Args:
        budget: query budget K in (0, 1]: the allowed discounted fraction of steps with a query.
        lr: dual step size alpha_lambda (> 0).
        init: initial lambda (>= 0).
        max_value: upper end of the projection interval [0, max_value] (keeps c bounded while the
            policy adapts; ``math.inf`` for the plain max(0, .) of eq. 4).
    """

    budget: float
    lr: float
    init: float = 0.0
    max_value: float = math.inf

    def __post_init__(self) -> None:
        if not (isinstance(self.budget, (int, float)) and 0.0 < self.budget <= 1.0):
            raise ValueError(f"budget K must be in (0, 1], got {self.budget!r}")
        if not self.lr > 0.0:
            raise ValueError(f"dual step size lr must be > 0, got {self.lr!r}")
        if not self.max_value > 0.0:
            raise ValueError(f"max_value must be > 0, got {self.max_value!r}")
        if not 0.0 <= self.init <= self.max_value:
            raise ValueError(f"init must be in [0, max_value={self.max_value}], got {self.init!r}")
        self.value: float = float(self.init)

    def update(self, ratio) -> float:
        """One step of eq. 4 with the realised query ratio of the batch; returns the new lambda."""
        r = _to_float(ratio)
        if not math.isfinite(r):
            raise ValueError(f"query ratio must be finite, got {r}")
        self.value = min(max(self.value + self.lr * (r - self.budget), 0.0), self.max_value)
        return self.value

    def state_dict(self) -> dict:
        return {"budget": self.budget, "lr": self.lr, "max_value": self.max_value, "value": self.value}

    def load_state_dict(self, state: dict) -> None:
        self.value = float(state["value"])
