"""Network building blocks shared by the learners: one MLP helper, the critic ensemble, the squashed Gaussian.

* :func:`mlp`: the only MLP constructor of the project (PPO's actor-critic, the SAC steering nets).
* :class:`EnsembleQ`: ``E`` independent Q-MLPs evaluated in one batched matmul per layer.
* :class:`SquashedNormal` / :class:`TanhGaussianHead`: SAC's bounded Gaussian policy head.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["ACTIVATIONS", "mlp", "EnsembleLinear", "EnsembleLayerNorm", "EnsembleQ", "SquashedNormal", "TanhGaussianHead"]

ACTIVATIONS = {"swish": nn.SiLU, "silu": nn.SiLU, "tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}
"""Activation names accepted by :func:`mlp` (``swish`` = ``silu``, as Brax names it)."""


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int | None = None, activation: str = "relu",
        layer_norm: bool = False) -> nn.Sequential:
    """Linear -> [LayerNorm] -> activation per hidden layer, then an optional linear output layer."""
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers.append(nn.Linear(d, h))
        if layer_norm:
            layers.append(nn.LayerNorm(h))
        layers.append(ACTIVATIONS[activation]())
        d = h
    if out_dim is not None:
        layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


class EnsembleLinear(nn.Module):
    """``E`` independent linear layers applied in one batched matmul: ``[E, B, in] -> [E, B, out]``."""

    def __init__(self, num: int, in_dim: int, out_dim: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(num, in_dim, out_dim))
        self.bias = nn.Parameter(torch.empty(num, 1, out_dim))
        bound = 1.0 / math.sqrt(in_dim)  # nn.Linear's default init, per member
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: Tensor) -> Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class EnsembleLayerNorm(nn.Module):
    """LayerNorm over the last dim with a separate gain and bias per ensemble member: ``[E, B, d]``."""

    def __init__(self, num: int, dim: int):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(num, 1, dim))
        self.bias = nn.Parameter(torch.zeros(num, 1, dim))

    def forward(self, x: Tensor) -> Tensor:
        return F.layer_norm(x, x.shape[-1:]) * self.weight + self.bias


class EnsembleQ(nn.Module):
    """``num_q`` independent Q-MLPs (hidden -> LayerNorm -> ReLU, DSRL) evaluated together: ``[B, D] -> [E, B]``."""

    def __init__(self, in_dim: int, hidden: Sequence[int] = (128, 128, 128), num_q: int = 10, layer_norm: bool = True):
        super().__init__()
        self.num_q = num_q
        self.linears = nn.ModuleList()
        self.norms = nn.ModuleList()
        d = in_dim
        for h in hidden:
            self.linears.append(EnsembleLinear(num_q, d, h))
            self.norms.append(EnsembleLayerNorm(num_q, h) if layer_norm else nn.Identity())
            d = h
        self.out = EnsembleLinear(num_q, d, 1)

    def forward(self, x: Tensor) -> Tensor:
        h = x.unsqueeze(0).expand(self.num_q, *x.shape)
        for lin, norm in zip(self.linears, self.norms):
            h = F.relu(norm(lin(h)))
        return self.out(h).squeeze(-1)


class SquashedNormal:
    """Diagonal Gaussian pushed through ``scale * tanh``: actions in ``(-scale, scale)``.

    ``log_prob`` includes the tanh and scale Jacobians, so the entropy SAC regularises is the one
    of the bounded action actually executed.
    """

    def __init__(self, mean: Tensor, log_std: Tensor, scale: Tensor | float = 1.0):
        self.mean = mean
        self.std = log_std.exp()
        self.scale = torch.as_tensor(scale, dtype=mean.dtype, device=mean.device)

    def rsample(self, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Reparameterised sample and its log-probability (summed over the last dim)."""
        eps = torch.randn(self.mean.shape, generator=generator, dtype=self.mean.dtype, device=self.mean.device)
        u = self.mean + self.std * eps
        logp = (-0.5 * eps.pow(2) - self.std.log() - 0.5 * math.log(2 * math.pi)).sum(-1)
        # log(1 - tanh(u)^2) computed stably
        logp = logp - (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1)
        logp = logp - torch.log(self.scale).expand_as(u).sum(-1)
        return self.scale * torch.tanh(u), logp

    def mode(self) -> Tensor:
        """Deterministic action (evaluation / deployment)."""
        return self.scale * torch.tanh(self.mean)


class TanhGaussianHead(nn.Module):
    """Features -> state-dependent mean and log-std -> :class:`SquashedNormal` (DSRL's actor head)."""

    def __init__(
        self,
        in_dim: int,
        action_dim: int,
        scale: Tensor | float = 1.0,
        log_std_min: float = -20.0,
        log_std_max: float = 2.0,
        init_scale: float = 1e-2,
    ):
        super().__init__()
        self.mean = nn.Linear(in_dim, action_dim)
        self.log_std = nn.Linear(in_dim, action_dim)
        for layer in (self.mean, self.log_std):  # small output init: near-zero, near-unit-std start
            nn.init.uniform_(layer.weight, -init_scale, init_scale)
            nn.init.zeros_(layer.bias)
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float32).expand(action_dim).clone())
        self.log_std_min, self.log_std_max = log_std_min, log_std_max

    def forward(self, h: Tensor) -> SquashedNormal:
        log_std = self.log_std(h).clamp(self.log_std_min, self.log_std_max)
        return SquashedNormal(self.mean(h), log_std, self.scale)
