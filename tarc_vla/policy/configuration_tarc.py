"""Configuration of the TARC steering policy for a frozen pi0 (lerobot policy type ``"tarc"``).

The policy steers pi0 through its initial flow noise (DSRL) and, in addition, chooses how many of
the chunk's actions L are executed before pi0 is queried again (the time-adaptive policy of the
paper, section 3; L in [l_min, l_max], default [5, 50]). Defaults are DSRL's settings for pi0 on
LIBERO and the paper's VLA settings (section 4): 64x64 agentview CNN + 8-D proprio, actor MLP
3x128, a 10-Q critic ensemble 3x128 with LayerNorm, tanh-bounded noise of magnitude 1.0.

Registered with lerobot (``@PreTrainedConfig.register_subclass("tarc")``) so that a TARC checkpoint
folder (``pretrained_model/``) loads through lerobot's factory (``lerobot-eval --policy.path=...``):
lerobot resolves ``tarc_vla.policy.modeling_tarc.TarcPolicy`` and
``tarc_vla.policy.processor_tarc.make_tarc_pre_post_processors`` from this module's name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature, PreTrainedConfig
from lerobot.optim import AdamConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from tarc_core.settings import flag_of, setting
from tarc_vla import DEFAULT_BASE

__all__ = ["TarcConfig", "NOISE_SHAPES", "WARMUP_NOISES", "ENCODERS", "DTYPES", "resolve_device"]

NOISE_SHAPES = ("tiled", "full")
WARMUP_NOISES = ("gaussian", "uniform", "actor")
ENCODERS = ("cnn", "prefix")
DTYPES = ("float32", "bfloat16")


def resolve_device(device: str | None) -> str:
    """``"auto"`` (or None): cuda when available, else cpu; any other name as given."""
    if device in (None, "auto"):
        return "cuda" if torch.cuda.is_available() else "cpu"
    return device


def _libero_inputs(size: int = 256) -> dict[str, PolicyFeature]:
    """lerobot's LIBERO observation after its env processor: two ``size`` x ``size`` cameras (lerobot's
    default 256) and the 8-D state."""
    return {
        f"{OBS_IMAGES}.image": PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size)),
        f"{OBS_IMAGES}.image2": PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size)),
        OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(8,)),
    }


def with_image_size(features: dict[str, PolicyFeature], size: int) -> dict[str, PolicyFeature]:
    """``features`` with every camera at ``size`` x ``size`` (what the env renders, e.g. a 96 x 96 base's
    resolution), so a saved policy's metadata says what it was trained on."""
    return {k: PolicyFeature(type=f.type, shape=(f.shape[0], size, size)) if f.type is FeatureType.VISUAL else f
            for k, f in features.items()}


@PreTrainedConfig.register_subclass("tarc")
@dataclass
class TarcConfig(PreTrainedConfig):
    """TARC steering policy on a frozen pi0.

    Base controller:
        base: pi0 checkpoint, a Hub id, a local folder in lerobot's layout, or ``"tiny"`` (a small
            random pi0 for tests and smoke runs only; it cannot solve tasks).
        base_dtype: ``"float32"`` or ``"bfloat16"`` for the frozen pi0.
        chunk_size / noise_dim: pi0's chunk length (50) and noise width (32 = max_action_dim).

    Steering action (DSRL):
        noise_shape: ``"tiled"``: one ``noise_dim`` vector tiled over the chunk (DSRL reference
            code); ``"full"``: a ``chunk_size x noise_dim`` noise (the paper's text).
        action_magnitude: the noise is ``action_magnitude * tanh(Gaussian)`` (1.0 on LIBERO).
        init_std: the actor Gaussian's initial std before the tanh (DSRL: 1), its initial spread.
        warmup_noise: the steering noise of the random warm-up decisions: ``"gaussian"`` N(0, 1)
            (DSRL), ``"uniform"`` U(-m, m), ``"actor"`` m tanh(N(0, init_std)) (an untrained actor);
            in the chosen noise shape, L uniform.

    Chunk-length head (TARC, eq. 2's duration):
        l_min, l_max: range of L, the number of chunk actions executed before re-querying pi0.
        fixed_length: set for the fixed-query-frequency baseline (QF, DSRL): L is constant and
            the head is absent (``None`` = adaptive).
        separate_length_net: the chunk-length head gets its own encoder and MLP (of the actor's
            sizes) instead of sharing the noise head's, so the gradients of L's log-probability and
            of its entropy never reach the noise features (an ablation; off: one actor network).

    Observation encoder:
        encoder: ``"cnn"``: DSRL's 64x64 agentview CNN (4 conv 3x3, 32 channels, strides 2,1,1,1,
            no padding) -> Dense(latent_dim) -> LayerNorm -> tanh; ``"prefix"``: pi0's last prefix
            token (``prefix_dim``) -> Dense(latent_dim) -> LayerNorm -> tanh. Both concatenate the
            8-D proprio (eef position, axis-angle, gripper qpos) after the bottleneck. Actor and
            critic have separate encoders.

    Networks:
        actor_hidden: actor MLP (3 x 128); critic_hidden, num_q: Q ensemble (10 x 3 x 128, LayerNorm).
    """

    base: str = setting(DEFAULT_BASE, "frozen pi0: Hub id, local lerobot checkpoint folder, or 'tiny' (random small "
                        "pi0, offline smoke runs only)")
    base_dtype: str = setting("float32", "dtype of the frozen pi0", flag="dtype", choices=DTYPES)
    device: str | None = setting("auto", "torch device: auto (cuda if available), cpu, cuda, cuda:1 ...")
    chunk_size: int = 50
    noise_dim: int = 32
    env_action_dim: int = 7

    noise_shape: str = setting("tiled", "steering noise: one 32-D vector tiled over the chunk, or full 50x32",
                               flag="noise", choices=NOISE_SHAPES)
    action_magnitude: float = 1.0
    init_std: float = setting(1.0, "initial std of the actor's Gaussian before the tanh (DSRL: 1)")
    warmup_noise: str = setting("gaussian", "noise of the random warm-up decisions: N(0,1) (DSRL), U(-m,m), or an "
                                "untrained actor's m tanh(N(0,init_std))", choices=WARMUP_NOISES)

    l_min: int = setting(5, "shortest chunk length L")
    l_max: int = setting(50, "longest chunk length L (<= pi0's chunk size)")
    fixed_length: int | None = setting(None, "fixed query frequency: execute N actions, re-query (no chunk-length "
                                       "head)", flag="qf", metavar="N")
    separate_length_net: bool = setting(False, "give the chunk-length head its own encoder and MLP instead of "
                                        "sharing the noise head's (L's gradients then never reach the noise features)")

    encoder: str = setting("cnn", "steering observation: 64x64 agentview CNN, or pi0's prefix features",
                           choices=ENCODERS)
    image_key: str = f"{OBS_IMAGES}.image"
    state_key: str = OBS_STATE
    image_size: int = 64
    state_dim: int = 8
    cnn_channels: int = 32
    cnn_kernel: int = 3
    cnn_strides: list[int] = field(default_factory=lambda: [2, 1, 1, 1])
    latent_dim: int = 50
    prefix_dim: int = 2048

    actor_hidden: list[int] = field(default_factory=lambda: [128, 128, 128])
    critic_hidden: list[int] = field(default_factory=lambda: [128, 128, 128])
    num_q: int = 10
    log_std_min: float = -20.0
    log_std_max: float = 2.0

    # Normalisation happens inside the frozen pi0's own processors; the steering nets see raw inputs.
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    def __post_init__(self) -> None:
        self.device = resolve_device(self.device)  # before lerobot's own (noisy) auto-selection
        super().__post_init__()
        if not self.input_features:
            self.input_features = _libero_inputs()
        if not self.output_features:
            self.output_features = {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(self.env_action_dim,))}
        self._validate()

    def _validate(self) -> None:
        """One-line ValueErrors naming the bad value (by its flag) and what is allowed."""
        for name, allowed in (("noise_shape", NOISE_SHAPES), ("encoder", ENCODERS), ("base_dtype", DTYPES),
                              ("warmup_noise", WARMUP_NOISES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{flag_of(TarcConfig, name)} {getattr(self, name)!r} is unknown; "
                                 f"allowed: {', '.join(allowed)}")
        for name in ("l_min", "l_max", "fixed_length"):
            v = getattr(self, name)
            if v is not None and not 1 <= v <= self.chunk_size:
                raise ValueError(f"{flag_of(TarcConfig, name)} {v} is outside [1, {self.chunk_size}] (pi0's chunk size)")
        if self.l_min > self.l_max:
            raise ValueError(f"--l-min {self.l_min} is larger than --l-max {self.l_max}; need l-min <= l-max")
        if self.separate_length_net and not self.adaptive:
            raise ValueError(f"--separate-length-net needs the chunk-length head, which --qf {self.fixed_length} "
                             "removes; drop one of the two")
        if not self.action_magnitude > 0:
            raise ValueError(f"action_magnitude must be > 0, got {self.action_magnitude}")
        if not (math.isfinite(self.init_std) and self.init_std > 0):
            raise ValueError(f"--init-std must be > 0, got {self.init_std}")

    # ------------------------------------------------------------------ derived sizes
    @property
    def adaptive(self) -> bool:
        """True when the chunk-length head is present (TARC); False for the fixed-QF baseline."""
        return self.fixed_length is None

    @property
    def noise_numel(self) -> int:
        return self.noise_dim if self.noise_shape == "tiled" else self.chunk_size * self.noise_dim

    @property
    def steering_action_dim(self) -> int:
        """Flat action of the SAC actor: the noise, plus one dim for L when adaptive."""
        return self.noise_numel + (1 if self.adaptive else 0)

    # ------------------------------------------------------------------ lerobot's abstract API
    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamConfig:
        # The SAC optimisers live in tarc_core.sac (actor 1e-4, critic and temperature 3e-4); this
        # preset only satisfies lerobot's interface (actor learning rate).
        return AdamConfig(lr=1e-4)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if self.image_key not in self.input_features and self.encoder == "cnn":
            raise ValueError(f"image_key {self.image_key!r} is not among the input features {sorted(self.input_features)}")
