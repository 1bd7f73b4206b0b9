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

    def forward(self, x: Tensor, members: Tensor | None = None) -> Tensor:
        w, b = (self.weight, self.bias) if members is None else (self.weight[members], self.bias[members])
        return torch.addcmul(b, F.layer_norm(x, x.shape[-1:]), w)  # one fused kernel for the affine part


class EnsembleQ(nn.Module):
    """``num_q`` independent Q-MLPs (hidden -> LayerNorm -> ReLU, DSRL) evaluated together: ``[B, D] -> [E, B]``.

    ``forward(x, members)`` evaluates only the listed members (``[M] -> [M, B]``), e.g. the random pair of
    a REDQ-style target, at ``M / E`` of the cost. :meth:`start_at` makes an untrained ensemble predict
    one value everywhere (e.g. the value of failing).
    """

    def __init__(self, in_dim: int, hidden: Sequence[int] = (128, 128, 128), num_q: int = 10, layer_norm: bool = True):
        super().__init__()
        self.num_q = num_q
        dims = [in_dim, *hidden]
        self.linears = nn.ModuleList(EnsembleLinear(num_q, a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.norms = nn.ModuleList(EnsembleLayerNorm(num_q, h) for h in hidden) if layer_norm else None
        d = dims[-1]
        self.out = EnsembleLinear(num_q, d, 1)

    @torch.no_grad()
    def start_at(self, value: float, weight_scale: float = 1e-2) -> None:
        """Output bias ``value`` and output weights ``weight_scale`` x their init: Q ~ ``value`` for any input."""
        self.out.weight.mul_(weight_scale)
        self.out.bias.fill_(value)

    def forward(self, x: Tensor, members: Tensor | None = None) -> Tensor:
        m = self.num_q if members is None else int(members.numel())
        h = x.unsqueeze(0).expand(m, *x.shape)
        for i, lin in enumerate(self.linears):
            w, b = (lin.weight, lin.bias) if members is None else (lin.weight[members], lin.bias[members])
            h = torch.baddbmm(b, h, w)
            h = F.relu(self.norms[i](h, members) if self.norms is not None else h)
        w, b = (self.out.weight, self.out.bias) if members is None else (self.out.weight[members], self.out.bias[members])
        return torch.baddbmm(b, h, w).squeeze(-1)


class SquashedNormal:
    """Diagonal Gaussian pushed through ``scale * tanh``: actions in ``(-scale, scale)``.

    ``log_prob`` includes the tanh and scale Jacobians, so the entropy SAC regularises is the one
    of the bounded action actually executed. :meth:`rsample_dims` keeps the log-probability per
    action dimension (a learner with several entropy groups sums it per group).
    """

    def __init__(self, mean: Tensor, log_std: Tensor, scale: Tensor | float = 1.0):
        self.mean = mean
        self.std = log_std.exp()
        self.scale = torch.as_tensor(scale, dtype=mean.dtype, device=mean.device)

    @classmethod
    def concat(cls, parts: Sequence["SquashedNormal"]) -> "SquashedNormal":
        """The joint of independent parts over their concatenated dims (e.g. heads on separate networks):
        its per-dim log-probabilities, samples and mode are the parts' side by side."""
        out = cls.__new__(cls)
        out.mean = torch.cat([p.mean for p in parts], dim=-1)
        out.std = torch.cat([p.std for p in parts], dim=-1)
        out.scale = torch.cat([p.scale.expand(p.mean.shape[-1:]) for p in parts])
        return out

    def rsample_dims(self, generator: torch.Generator | None = None, eps: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Reparameterised sample and its log-probability per dimension (same shape as the sample).

        ``eps``: the standard-normal draw, drawn here from ``generator`` when not given (a compiled
        learner draws it outside its graph)."""
        if eps is None:
            eps = torch.randn(self.mean.shape, generator=generator, dtype=self.mean.dtype, device=self.mean.device)
        u = self.mean + self.std * eps
        logp = -0.5 * eps.pow(2) - self.std.log() - 0.5 * math.log(2 * math.pi)
        # log(1 - tanh(u)^2) computed stably
        logp = logp - 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
        logp = logp - torch.log(self.scale).expand_as(u)
        return self.scale * torch.tanh(u), logp

    def rsample(self, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Reparameterised sample and its log-probability (summed over the last dim)."""
        action, logp = self.rsample_dims(generator)
        return action, logp.sum(-1)

    def mode(self) -> Tensor:
        """Deterministic action (evaluation / deployment)."""
        return self.scale * torch.tanh(self.mean)


class TanhGaussianHead(nn.Module):
    """Features -> state-dependent mean and log-std -> :class:`SquashedNormal` (DSRL's actor head).

    ``init_std`` is the Gaussian's initial std before the tanh (DSRL: 1), i.e. the initial spread of
    the executed action.
    """

    def __init__(
        self,
        in_dim: int,
        action_dim: int,
        scale: Tensor | float = 1.0,
        log_std_min: float = -20.0,
        log_std_max: float = 2.0,
        init_scale: float = 1e-2,
        init_std: float = 1.0,
    ):
        super().__init__()
        self.mean = nn.Linear(in_dim, action_dim)
        self.log_std = nn.Linear(in_dim, action_dim)
        for layer in (self.mean, self.log_std):  # small output init: mean near 0, std near init_std
            nn.init.uniform_(layer.weight, -init_scale, init_scale)
            nn.init.zeros_(layer.bias)
        nn.init.constant_(self.log_std.bias, math.log(init_std))
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float32).expand(action_dim).clone())
        self.log_std_min, self.log_std_max = log_std_min, log_std_max

    def forward(self, h: Tensor) -> SquashedNormal:
        log_std = self.log_std(h).clamp(self.log_std_min, self.log_std_max)
        return SquashedNormal(self.mean(h), log_std, self.scale)
