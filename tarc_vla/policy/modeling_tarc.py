"""TARC steering policy for a frozen pi0: DSRL noise steering plus a chunk-length head.

At each decision the actor reads a small observation (64x64 agentview + 8-D proprio, or pi0's
prefix features) and outputs one flat action ``a = [noise, l]``:

* ``noise``: pi0's initial flow noise, ``action_magnitude * tanh(Gaussian)`` (DSRL), either one
  32-D vector tiled over the chunk or a full 50x32 noise;
* ``l`` in [-1, 1] (adaptive mode only): the chunk length ``L = round(l_min + (l + 1)/2 (l_max - l_min))``,
  the number of chunk actions executed before pi0 is queried again.

How the chunk-length head fits SAC (design decision). L is ordinal (neighbouring lengths behave
alike), so it is one more *continuous* dimension of the same squashed Gaussian rather than a
categorical head: one policy distribution, one temperature, one target entropy ``-dim/2``, and the
DSRL code path is unchanged when L is fixed (the dim is simply absent). The executed action is the
*rounded* L: the replay stores the quantised ``l`` and the critic always evaluates the quantised
value, so Q(s, noise, L) is a function of the L actually run. In the actor update the rounding is a
straight-through estimator (forward: quantised, backward: identity), which lets the critic's
gradient in ``l`` move the head between neighbouring integers. ``separate_length_net`` keeps the one
distribution but computes L's dim on its own encoder and MLP (an ablation of the shared features).

``TarcPolicy`` is a lerobot ``PreTrainedPolicy`` (type ``"tarc"``): ``select_action`` executes the
adaptive schedule (pi0 is re-queried only when the chosen L actions are used up) and the weights
save/load in lerobot's layout. The frozen pi0 is *not* part of the state dict: it is referenced by
``config.base`` and loaded on first use (or attached by the trainer, which already holds it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lerobot.policies.pretrained import PreTrainedPolicy
from tarc_core.networks import EnsembleQ, SquashedNormal, TanhGaussianHead, mlp

from tarc_vla.policy.configuration_tarc import TarcConfig

__all__ = [
    "TarcPolicy",
    "SteeringEncoder",
    "SteeringActor",
    "SteeringCritic",
    "Decision",
    "length_to_unit",
    "unit_to_length",
    "steering_observation",
    "steering_obs_spec",
    "augment_images",
]


# ---------------------------------------------------------------------------------- chunk length
def unit_to_length(u: Tensor, l_min: int, l_max: int) -> Tensor:
    """Head output ``u`` in [-1, 1] -> integer chunk length in [l_min, l_max] (nearest integer)."""
    x = (u.clamp(-1.0, 1.0) + 1.0) * 0.5 * (l_max - l_min) + l_min
    return torch.round(x).long().clamp(l_min, l_max)


def length_to_unit(length: Tensor, l_min: int, l_max: int) -> Tensor:
    """Integer chunk length -> its point in [-1, 1] (inverse of :func:`unit_to_length` on integers)."""
    if l_max == l_min:
        return torch.zeros_like(length, dtype=torch.float32)
    return (length.float() - l_min) / (l_max - l_min) * 2.0 - 1.0


def _quantize_length_dim(action: Tensor, cfg: TarcConfig) -> Tensor:
    """Replace the last (L) dim by its quantised value, straight-through for gradients."""
    if not cfg.adaptive:
        return action
    u = action[..., -1]
    q = length_to_unit(unit_to_length(u, cfg.l_min, cfg.l_max), cfg.l_min, cfg.l_max).to(u.dtype)
    u_st = u + (q - u).detach()
    return torch.cat([action[..., :-1], u_st.unsqueeze(-1)], dim=-1)


# ---------------------------------------------------------------------------------- observation
def steering_obs_spec(cfg: TarcConfig) -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
    """Per-decision observation the steering nets read (and the replay stores)."""
    spec: dict[str, tuple[tuple[int, ...], torch.dtype]] = {"state": ((cfg.state_dim,), torch.float32)}
    if cfg.encoder == "cnn":
        spec["image"] = ((3, cfg.image_size, cfg.image_size), torch.uint8)
    else:
        spec["features"] = ((cfg.prefix_dim,), torch.float32)
    return spec


def _image_uint8(img: Tensor, size: int) -> Tensor:
    """lerobot image (float [0,1] or uint8, channel-first or -last) -> uint8 [B, 3, size, size]."""
    if img.dim() == 3:
        img = img.unsqueeze(0)
    if img.shape[-1] == 3 and img.shape[1] != 3:
        img = img.permute(0, 3, 1, 2)
    x = img.float()
    if img.dtype == torch.uint8:
        x = x / 255.0
    x = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return (x.clamp(0.0, 1.0) * 255.0).round().to(torch.uint8)


def steering_observation(batch: dict, cfg: TarcConfig, backbone=None) -> dict[str, Tensor]:
    """Build the steering observation from lerobot's LIBERO batch (images already upright).

    ``cnn``: the agentview image resized to 64x64 (uint8) + ``observation.state`` (8-D proprio);
    ``prefix``: pi0's prefix features (``backbone.prefix_features``) + the proprio.
    """
    state = batch[cfg.state_key].detach().float().cpu()
    if state.dim() == 1:
        state = state.unsqueeze(0)
    obs = {"state": state[:, : cfg.state_dim]}
    if cfg.encoder == "cnn":
        obs["image"] = _image_uint8(batch[cfg.image_key].detach().cpu(), cfg.image_size)
    else:
        if backbone is None:
            raise ValueError("encoder='prefix' needs the pi0 backbone to compute prefix features")
        obs["features"] = backbone.prefix_features(batch).detach().float().cpu()
    return obs


def augment_images(obs: dict[str, Tensor], generator: torch.Generator | None = None, pad: int = 4) -> dict[str, Tensor]:
    """DSRL augmentation of the ``image`` entry: random shift (replicate-pad ``pad``, random crop)
    and colour jitter (brightness, contrast, saturation, hue), independently per sample."""
    if "image" not in obs:
        return obs
    img = obs["image"]
    B, C, H, W = img.shape
    dev = img.device
    x = img.float() / 255.0
    # random crop after replicate padding, one integer shift per sample (vectorised via gather)
    xp = F.pad(x, (pad, pad, pad, pad), mode="replicate")
    sx = torch.randint(0, 2 * pad + 1, (B,), generator=generator).to(dev)
    sy = torch.randint(0, 2 * pad + 1, (B,), generator=generator).to(dev)
    rows = (sy.view(B, 1) + torch.arange(H, device=dev).view(1, H)).view(B, 1, H, 1).expand(B, C, H, W + 2 * pad)
    x = xp.gather(2, rows)
    cols = (sx.view(B, 1) + torch.arange(W, device=dev).view(1, W)).view(B, 1, 1, W).expand(B, C, H, W)
    x = x.gather(3, cols)

    def factor(lo: float, hi: float) -> Tensor:
        return (lo + (hi - lo) * torch.rand(B, generator=generator)).to(dev).view(B, 1, 1, 1)

    x = x * factor(0.6, 1.4)  # brightness
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = (x - mean) * factor(0.6, 1.4) + mean  # contrast
    gray = (0.299 * x[:, 0:1] + 0.587 * x[:, 1:2] + 0.114 * x[:, 2:3])
    x = (x - gray) * factor(0.6, 1.4) + gray  # saturation
    # hue: rotate the chroma plane in YIQ space by a random angle in [-0.1, 0.1] turns
    theta = (factor(-0.1, 0.1) * 2 * math.pi).view(B)
    to_yiq = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]], device=dev)
    yiq = torch.einsum("ij,bjhw->bihw", to_yiq, x)
    cos, sin = theta.cos().view(B, 1, 1), theta.sin().view(B, 1, 1)
    i, q = yiq[:, 1], yiq[:, 2]
    yiq = torch.stack([yiq[:, 0], cos * i - sin * q, sin * i + cos * q], dim=1)
    x = torch.einsum("ij,bjhw->bihw", torch.linalg.inv(to_yiq), yiq)
    out = dict(obs)
    out["image"] = (x.clamp(0.0, 1.0) * 255.0).round().to(torch.uint8)
    return out


# ---------------------------------------------------------------------------------- networks
class SteeringEncoder(nn.Module):
    """DSRL encoder: CNN (or prefix-feature projection) -> Dense(latent) -> LayerNorm -> tanh, + proprio."""

    def __init__(self, cfg: TarcConfig):
        super().__init__()
        self.kind = cfg.encoder
        if cfg.encoder == "cnn":
            layers: list[nn.Module] = []
            c, size = 3, cfg.image_size
            for s in cfg.cnn_strides:
                layers += [nn.Conv2d(c, cfg.cnn_channels, cfg.cnn_kernel, stride=s, padding=0), nn.ReLU()]
                c = cfg.cnn_channels
                size = (size - cfg.cnn_kernel) // s + 1
            self.trunk = nn.Sequential(*layers, nn.Flatten())
            in_dim = c * size * size
        else:
            self.trunk = nn.Identity()
            in_dim = cfg.prefix_dim
        self.bottleneck = nn.Sequential(nn.Linear(in_dim, cfg.latent_dim), nn.LayerNorm(cfg.latent_dim), nn.Tanh())
        self.out_dim = cfg.latent_dim + cfg.state_dim

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        if self.kind == "cnn":
            x = obs["image"].float() / 255.0
        else:
            x = obs["features"].float()
        return torch.cat([self.bottleneck(self.trunk(x)), obs["state"].float()], dim=-1)


class SteeringActor(nn.Module):
    """Encoder -> MLP (3x128) -> squashed Gaussian over ``[noise (scaled by action_magnitude), l]``.

    With ``separate_length_net`` the ``l`` dim comes from its own encoder -> MLP -> one-dim head, and the
    distribution is the joint of the two (:meth:`SquashedNormal.concat`): the same action, log-probability
    per dim and entropy groups, with no parameter shared between the noise and the chunk length.
    """

    def __init__(self, cfg: TarcConfig):
        super().__init__()
        own_length = cfg.separate_length_net  # the config allows it only with the adaptive head
        self.encoder = SteeringEncoder(cfg)
        self.trunk = mlp(self.encoder.out_dim, cfg.actor_hidden)
        dim = cfg.noise_numel if own_length else cfg.steering_action_dim
        scale = torch.full((dim,), float(cfg.action_magnitude))
        if cfg.adaptive and not own_length:
            scale[-1] = 1.0  # the chunk-length coordinate lives in [-1, 1]
        head = dict(log_std_min=cfg.log_std_min, log_std_max=cfg.log_std_max, init_std=cfg.init_std)
        self.head = TanhGaussianHead(cfg.actor_hidden[-1], dim, scale, **head)
        self.length_net = None
        if own_length:
            encoder = SteeringEncoder(cfg)
            self.length_net = nn.Sequential(encoder, mlp(encoder.out_dim, cfg.actor_hidden),
                                            TanhGaussianHead(cfg.actor_hidden[-1], 1, 1.0, **head))

    def forward(self, obs: dict[str, Tensor]) -> SquashedNormal:
        dist = self.head(self.trunk(self.encoder(obs)))
        return dist if self.length_net is None else SquashedNormal.concat([dist, self.length_net(obs)])


class SteeringCritic(nn.Module):
    """Own encoder -> Q ensemble (10 x 3x128, LayerNorm) on ``[features, noise, quantised l]`` -> ``[E, B]``
    (``members``: only those ensemble members, ``[M, B]``)."""

    def __init__(self, cfg: TarcConfig):
        super().__init__()
        self.cfg = cfg
        self.num_q = cfg.num_q
        self.encoder = SteeringEncoder(cfg)
        self.q = EnsembleQ(self.encoder.out_dim + cfg.steering_action_dim, cfg.critic_hidden, cfg.num_q, layer_norm=True)

    def forward(self, obs: dict[str, Tensor], action: Tensor, members: Tensor | None = None) -> Tensor:
        a = _quantize_length_dim(action, self.cfg)
        return self.q(torch.cat([self.encoder(obs), a], dim=-1), members)


# ---------------------------------------------------------------------------------- policy
@dataclass
class Decision:
    """One steering decision for a batch of envs."""

    action: Tensor  # [B, A] flat steering action (quantised l), what the replay stores
    noise: Tensor  # [B, noise_dim] (tiled) or [B, chunk, noise_dim] (full), pi0's input noise
    lengths: Tensor  # [B] int64 chunk length L


def index_batch(batch: dict, idx: Tensor) -> dict:
    """Rows ``idx`` of a lerobot observation batch (tensors and per-env lists such as ``task``)."""
    out = {}
    n = None
    for v in batch.values():
        if isinstance(v, Tensor) and v.dim() > 0:
            n = v.shape[0]
            break
    il = idx.tolist()
    for k, v in batch.items():
        if isinstance(v, Tensor) and v.dim() > 0 and v.shape[0] == n:
            out[k] = v[idx.to(v.device)]
        elif isinstance(v, (list, tuple)) and n is not None and len(v) == n:
            out[k] = type(v)(v[i] for i in il)
        else:
            out[k] = v
    return out


class TarcPolicy(PreTrainedPolicy):
    """lerobot policy ``"tarc"``: steering actor(-critic) + frozen pi0 with an adaptive query schedule."""

    config_class = TarcConfig
    name = "tarc"

    def __init__(self, config: TarcConfig, **kwargs):
        super().__init__(config)
        self.config = config
        self.actor = SteeringActor(config)
        self.critic = SteeringCritic(config)
        self.__dict__["_backbone"] = None  # frozen pi0, kept outside the state dict
        self.reset()

    # -------------------------------------------------------------- the frozen base
    @property
    def backbone(self):
        """The frozen pi0 (``tarc_vla.backbone.pi0.Pi0Backbone``), loaded from ``config.base`` on first use."""
        if self.__dict__["_backbone"] is None:
            from tarc_vla.backbone.pi0 import Pi0Backbone

            device = str(self.config.device or "cpu")
            self.__dict__["_backbone"] = Pi0Backbone.load(self.config.base, device=device, dtype=self.config.base_dtype)
        return self.__dict__["_backbone"]

    def attach_backbone(self, backbone) -> None:
        """Use an already loaded pi0 (the trainer shares its own)."""
        self.__dict__["_backbone"] = backbone

    # -------------------------------------------------------------- decisions
    def decode(self, action: Tensor) -> Decision:
        """Flat steering action -> pi0 noise and chunk length (quantises the l coordinate)."""
        cfg = self.config
        noise = action[:, : cfg.noise_numel].float()
        if cfg.noise_shape == "full":
            noise = noise.reshape(-1, cfg.chunk_size, cfg.noise_dim)
        if cfg.adaptive:
            lengths = unit_to_length(action[:, -1], cfg.l_min, cfg.l_max)
            action = _quantize_length_dim(action.detach(), cfg)
        else:
            lengths = torch.full((action.shape[0],), int(cfg.fixed_length), dtype=torch.long, device=action.device)
        return Decision(action=action.detach(), noise=noise.detach(), lengths=lengths.cpu())

    @torch.no_grad()
    def decide(self, obs: dict[str, Tensor], deterministic: bool = True, generator: torch.Generator | None = None) -> Decision:
        """Steering decision from a steering observation (:func:`steering_observation`)."""
        dev = next(self.actor.parameters()).device
        dist = self.actor({k: v.to(dev) for k, v in obs.items()})
        action = dist.mode() if deterministic else dist.rsample(generator if dev.type == "cpu" else None)[0]
        return self.decode(action.cpu())

    def random_decision(self, batch_size: int, generator: torch.Generator | None = None) -> Decision:
        """Random steering action of the SAC warm-up (``config.warmup_noise``, in the actor's noise
        shape): N(0, 1) (DSRL), U(-m, m), or an untrained actor's m tanh(N(0, init_std)); L uniform."""
        cfg = self.config
        u = torch.rand(batch_size, cfg.steering_action_dim, generator=generator) * 2.0 - 1.0  # L's coordinate
        g = torch.randn(batch_size, cfg.noise_numel, generator=generator)
        noise = {"uniform": u[:, : cfg.noise_numel] * cfg.action_magnitude, "gaussian": g,
                 "actor": cfg.action_magnitude * torch.tanh(cfg.init_std * g)}[cfg.warmup_noise]
        return self.decode(torch.cat([noise, u[:, cfg.noise_numel:]], dim=-1))

    @torch.no_grad()
    def query(self, batch: dict, deterministic: bool = True, generator: torch.Generator | None = None) -> tuple[Decision, Tensor]:
        """One decision for every env in ``batch``: (decision, chunk ``[B, chunk, 7]``); one pi0 pass."""
        sobs = steering_observation(batch, self.config, self.backbone if self.config.encoder == "prefix" else None)
        decision = self.decide(sobs, deterministic=deterministic, generator=generator)
        chunk = self.backbone.sample_chunk(batch, decision.noise)
        return decision, chunk

    # -------------------------------------------------------------- lerobot API
    def reset(self) -> None:
        """Clear the per-env action queues (call at every env reset)."""
        self._chunk: Tensor | None = None  # [B, chunk, 7]
        self._length: Tensor | None = None  # [B] chosen L
        self._pos: Tensor | None = None  # [B] next index into the chunk
        self.decision_lengths: list[list[int]] = []  # per env: the L of every decision made

    @torch.no_grad()
    def select_action(self, batch: dict, **kwargs) -> Tensor:
        """One env action per env; pi0 is queried only for envs whose chosen L actions are used up
        (those envs are batched into one pi0 pass)."""
        B = next(v.shape[0] for v in batch.values() if isinstance(v, Tensor) and v.dim() > 0)
        if self._chunk is None or self._chunk.shape[0] != B:
            self._chunk = torch.zeros(B, self.config.chunk_size, self.config.env_action_dim)
            self._length = torch.zeros(B, dtype=torch.long)
            self._pos = torch.zeros(B, dtype=torch.long)
            self.decision_lengths = [[] for _ in range(B)]
        need = torch.nonzero(self._pos >= self._length).flatten()
        if need.numel():
            sub = batch if need.numel() == B else index_batch(batch, need)
            decision, chunk = self.query(sub, deterministic=True)
            self._chunk[need] = chunk.float().cpu()
            self._length[need] = decision.lengths
            self._pos[need] = 0
            for i, n in zip(need.tolist(), decision.lengths.tolist()):
                self.decision_lengths[i].append(int(n))
        action = self._chunk[torch.arange(B), self._pos]
        self._pos += 1
        return action.to(batch[self.config.state_key].device)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, **kwargs) -> Tensor:
        """The steered pi0 chunk for every env, truncated to the longest chosen L (rows past an env's
        own L are the rest of its pi0 chunk, which TARC would not execute)."""
        decision, chunk = self.query(batch, deterministic=True)
        return chunk[:, : int(decision.lengths.max())]

    def forward(self, batch: dict) -> tuple[Tensor, dict]:
        raise NotImplementedError(
            "TARC is trained online by soft actor-critic on the LIBERO simulator, not from a dataset: "
            "use `tarc-vla train` (lerobot-train cannot train this policy)."
        )

    def get_optim_params(self) -> dict:
        return self.actor.parameters()
