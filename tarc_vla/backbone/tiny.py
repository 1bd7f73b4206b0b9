"""A tiny pi0 for tests and smoke runs: lerobot's real ``PI0Policy`` with small widths, random weights.

FOR TESTS AND SMOKE RUNS ONLY: it has random weights and cannot solve any LIBERO task. It exists so
that the whole TARC pipeline (backbone -> steering -> trainer -> checkpoint -> lerobot policy) runs
offline on a CPU through the identical code path as the full-size checkpoint: the same lerobot
classes (``PI0Policy`` / ``PI0Pytorch`` / PaliGemma + Gemma expert / SigLIP), the same pre/post
processors (``make_pi0_pre_post_processors``: tokenizer, MEAN_STD normalisation of state and
actions), the same flow-matching sampler (10 Euler steps) and the same ``save_pretrained`` /
``from_pretrained`` checkpoint layout.

lerobot 0.6.1 cannot build a small pi0 from its config alone: only the variants ``gemma_2b`` and
``gemma_300m`` pass validation, and the vision projection (2048) and vocabulary (257152) are
hard-coded in ``PaliGemmaWithExpertModel``. :func:`tiny_dims` therefore swaps, for the duration of
model construction only, the Gemma-variant lookup and the two HF model classes that
``modeling_pi0`` builds, so that they read smaller sizes (:class:`TinyDims`). The 8 attention
heads that ``modeling_pi0`` hard-codes are kept. Everything else is lerobot's code, unchanged.

The PaliGemma tokenizer is on the Hub, so the tiny model ships its own word-level tokenizer,
trained here on the LIBERO task strings (``tokenizers`` library) and saved beside the weights.

A folder written by :func:`save_tiny_pi0` holds lerobot's files (``config.json``,
``model.safetensors``, ``policy_preprocessor.json`` ...) plus ``tarc_tiny.json`` (the dims) and
``tokenizer/``; ``Pi0Backbone.load(folder)`` recognises it and loads it with
``PI0Policy.from_pretrained`` inside :func:`tiny_dims`.
"""

from __future__ import annotations

import contextlib
import io
import json
import threading
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

TINY_MARKER = "tarc_tiny.json"
TOKENIZER_DIR = "tokenizer"

#: Camera keys and state size of lerobot's LIBERO env after its env processor (LiberoProcessorStep).
LIBERO_IMAGE_KEYS = ("observation.images.image", "observation.images.image2")
LIBERO_STATE_DIM = 8
LIBERO_ACTION_DIM = 7


@dataclass(frozen=True)
class TinyDims:
    """Sizes of the tiny pi0 (the full model: VLM width 2048 x 18 layers, expert 1024 x 18, SigLIP 1152 x 27)."""

    vlm_width: int = 64
    vlm_mlp: int = 128
    expert_width: int = 32
    expert_mlp: int = 64
    depth: int = 2  # VLM and expert share the depth (the expert attends to the VLM's KV cache per layer)
    num_heads: int = 8  # hard-coded in modeling_pi0.compute_layer_complete
    num_kv_heads: int = 1
    head_dim: int = 16
    vision_width: int = 64
    vision_mlp: int = 128
    vision_depth: int = 2
    vision_heads: int = 4
    patch_size: int = 28  # 224 / 28 = 8 -> 64 image tokens per camera (full: 14 -> 256)
    vocab_size: int = 512
    image_resolution: int = 224  # PI0Config.image_resolution (square; full pi0: 224)


_PATCH_LOCK = threading.RLock()


@contextlib.contextmanager
def tiny_dims(dims: TinyDims):
    """While active, ``modeling_pi0`` builds pi0 with the sizes in ``dims`` (construction only)."""
    from lerobot.policies.pi0 import modeling_pi0 as mp

    orig_cfg = mp.get_gemma_config
    orig_vlm = mp.PaliGemmaForConditionalGenerationWithPiGemma
    orig_expert = mp.PiGemmaForCausalLM

    def get_gemma_config(variant: str):
        width, mlp = (dims.vlm_width, dims.vlm_mlp) if variant == "gemma_2b" else (dims.expert_width, dims.expert_mlp)
        return mp.GemmaConfig(width=width, depth=dims.depth, mlp_dim=mlp, num_heads=dims.num_heads,
                              num_kv_heads=dims.num_kv_heads, head_dim=dims.head_dim)

    class TinyPaliGemma(orig_vlm):
        def __init__(self, config):
            v = config.vision_config
            v.hidden_size, v.intermediate_size = dims.vision_width, dims.vision_mlp
            v.num_hidden_layers, v.num_attention_heads = dims.vision_depth, dims.vision_heads
            v.patch_size = dims.patch_size
            v.projection_dim = config.text_config.hidden_size  # hard-coded 2048 upstream
            config.text_config.vocab_size = dims.vocab_size
            config._vocab_size = dims.vocab_size  # noqa: SLF001
            super().__init__(config)

    class TinyGemmaExpert(orig_expert):
        def __init__(self, config):
            config.vocab_size = dims.vocab_size
            super().__init__(config)

    with _PATCH_LOCK:
        mp.get_gemma_config = get_gemma_config
        mp.PaliGemmaForConditionalGenerationWithPiGemma = TinyPaliGemma
        mp.PiGemmaForCausalLM = TinyGemmaExpert
        try:
            yield
        finally:
            mp.get_gemma_config = orig_cfg
            mp.PaliGemmaForConditionalGenerationWithPiGemma = orig_vlm
            mp.PiGemmaForCausalLM = orig_expert


def libero_task_strings() -> list[str]:
    """Every task instruction of the LIBERO suites shipped with hf-libero (the tokenizer's corpus)."""
    from tarc_vla.env.assets import configure_libero

    configure_libero()
    from libero.libero import benchmark

    texts = []
    for name, cls in benchmark.get_benchmark_dict().items():
        with contextlib.suppress(Exception):
            texts += [t.language for t in cls().tasks]
    return sorted(set(texts))


def build_tokenizer(texts: list[str], vocab_size: int):
    """A lower-cased word-level tokenizer (``<pad>`` = 0, ``<unk>`` = 1, ``<bos>`` prepended, like PaliGemma)."""
    from tokenizers import Tokenizer, models, normalizers, pre_tokenizers, processors, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.WordLevel(unk_token="<unk>"))
    tok.normalizer = normalizers.Lowercase()
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    tok.train_from_iterator(texts, trainers.WordLevelTrainer(vocab_size=vocab_size,
                                                             special_tokens=["<pad>", "<unk>", "<bos>"]))
    tok.post_processor = processors.TemplateProcessing(single="<bos> $A", special_tokens=[("<bos>", 2)])
    return PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", unk_token="<unk>", bos_token="<bos>")


def libero_dataset_stats() -> dict[str, dict[str, torch.Tensor]]:
    """Normalisation stats for the tiny model: zero mean, unit std (it has no training data)."""
    return {
        "observation.state": {"mean": torch.zeros(LIBERO_STATE_DIM), "std": torch.ones(LIBERO_STATE_DIM)},
        "action": {"mean": torch.zeros(LIBERO_ACTION_DIM), "std": torch.ones(LIBERO_ACTION_DIM)},
    }


def libero_pi0_config(device: str = "cpu", dtype: str = "float32", image_resolution: int = 224):
    """lerobot's ``PI0Config`` with LIBERO's features (two 256x256 cameras, 8-D state, 7-D actions)."""
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies.pi0 import PI0Config

    img = PolicyFeature(type=FeatureType.VISUAL, shape=(3, 256, 256))
    return PI0Config(
        device=device,
        dtype=dtype,
        input_features={
            **{k: img for k in LIBERO_IMAGE_KEYS},
            "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(LIBERO_STATE_DIM,)),
        },
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(LIBERO_ACTION_DIM,))},
        image_resolution=(image_resolution, image_resolution),
    )


def build_tiny_pi0(seed: int = 0, dims: TinyDims = TinyDims(), device: str = "cpu", dtype: str = "float32",
                   dataset_stats: dict | None = None):
    """Build the tiny pi0 (random weights from ``seed``) and its processors.

    Returns ``(policy, preprocessor, postprocessor, tokenizer)``. With the default dims and stats
    (zero mean, unit std) it is for tests and smoke runs only; :mod:`tarc_vla.base.pretrain` builds a
    larger size with a dataset's stats here and trains it.
    """
    from lerobot.policies.pi0 import PI0Policy

    config = libero_pi0_config(device, dtype, dims.image_resolution)
    tokenizer = build_tokenizer(libero_task_strings(), dims.vocab_size)
    with torch.random.fork_rng(), tiny_dims(dims), contextlib.redirect_stdout(io.StringIO()):
        torch.manual_seed(seed)
        policy = PI0Policy(config)
    policy.eval()
    stats = libero_dataset_stats() if dataset_stats is None else dataset_stats
    pre, post = pi0_processors_with_tokenizer(config, tokenizer, stats)
    return policy, pre, post, tokenizer


def pi0_processors_with_tokenizer(config, tokenizer, dataset_stats):
    """``make_pi0_pre_post_processors`` with a local tokenizer object instead of the Hub's PaliGemma one.

    lerobot's factory names the tokenizer ("google/paligemma-3b-pt-224") and its step loads it at
    construction; the factory's step class is pointed at the local object for that one call.
    """
    from lerobot.policies.pi0 import make_pi0_pre_post_processors, processor_pi0

    orig = processor_pi0.TokenizerProcessorStep

    def local_step(**kwargs):
        kwargs.pop("tokenizer_name", None)
        return orig(tokenizer=tokenizer, **kwargs)

    with _PATCH_LOCK:
        processor_pi0.TokenizerProcessorStep = local_step
        try:
            return make_pi0_pre_post_processors(config, dataset_stats=dataset_stats)
        finally:
            processor_pi0.TokenizerProcessorStep = orig


def save_tiny_pi0(folder: str | Path, seed: int = 0, dims: TinyDims = TinyDims()) -> Path:
    """Write a tiny pi0 in lerobot's ``pretrained_model`` layout (+ ``tarc_tiny.json``, ``tokenizer/``)."""
    policy, pre, post, tokenizer = build_tiny_pi0(seed, dims)
    return write_pi0_folder(folder, policy, pre, post, tokenizer, dims, {"seed": seed})


def write_pi0_folder(folder: str | Path, policy, pre, post, tokenizer, dims: TinyDims, info: dict | None = None) -> Path:
    """lerobot's ``pretrained_model`` files + ``tokenizer/`` + ``tarc_tiny.json`` (dims and ``info``)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(folder)
    pre.save_pretrained(folder)
    post.save_pretrained(folder)
    tokenizer.save_pretrained(folder / TOKENIZER_DIR)
    (folder / TINY_MARKER).write_text(json.dumps({"tiny_dims": asdict(dims), **(info or {})}, indent=2))
    return folder


def read_tiny_dims(folder: Path) -> TinyDims | None:
    """The dims of a tiny folder written by :func:`save_tiny_pi0`, or None for a regular checkpoint."""
    marker = Path(folder) / TINY_MARKER
    if not marker.is_file():
        return None
    return TinyDims(**json.loads(marker.read_text())["tiny_dims"])
