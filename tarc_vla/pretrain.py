"""``tarc-vla pretrain``: behaviour-clone a small pi0 of lerobot's PI0 classes on LeRobotDataset demos.

The public pi0 LIBERO checkpoint needs a GPU; on a CPU the VLA study (issue #5) needs a base policy
that can succeed at all. This module trains one with pi0's own recipe, shrunk:

* **Model**: lerobot's ``PI0Policy`` built by :func:`tarc_vla.tiny.build_tiny_pi0` at the size
  :data:`SIZES` ``["small"]`` (widths, depth, image resolution chosen for a 2-core CPU; ``"tiny"`` is
  the random test model's size). Chunk of 50, 32-D noise, 10 Euler steps: unchanged.
* **Data**: lerobot's ``LeRobotDataset``. One pass reads every frame through lerobot's loader into
  memory, with the images already resized by pi0's own ``resize_with_pad`` to the model's
  resolution (kept as uint8), because decoding 256x256 frames for every batch would dominate a CPU
  step; each frame's target is pi0's chunk of the next 50 actions with ``action_is_pad``, built by
  the rule of lerobot's delta-timestamp loader (:func:`action_chunks`, tested equal to it).
* **Loss**: ``PI0Policy.forward`` (pi0's flow-matching loss: Beta-sampled time, Gaussian noise,
  velocity regression), on batches normalised by pi0's own preprocessor whose MEAN_STD stats are the
  dataset's (``LeRobotDataset.meta.stats``).
* **Optimiser**: pi0's AdamW and cosine-with-warm-up presets from ``PI0Config`` (betas 0.9/0.95,
  weight decay 0.01, grad-clip 1), with a from-scratch learning rate (:class:`PretrainConfig`).

Output ``OUT`` is a lerobot checkpoint folder: ``OUT/pretrained_model/`` (config.json,
model.safetensors, policy_pre/postprocessor with the dataset's stats, tokenizer/, tarc_tiny.json)
and ``OUT/training_state/`` (optimizer, scheduler, RNG, step) for ``--resume``, plus
``OUT/tensorboard/`` and ``OUT/pretrain_log.json``. ``--base OUT`` then loads it through
:meth:`tarc_vla.backbone.Pi0Backbone.load` exactly like the public pi0: same adapter, same noise
injection, same chunk of 50.

:func:`evaluate_base` measures the base success rate on LIBERO with i.i.d. Gaussian noise (what
pi0 does without steering), executing a fixed number of actions per chunk.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from .tiny import LIBERO_ACTION_DIM, LIBERO_IMAGE_KEYS, LIBERO_STATE_DIM, TinyDims

#: Model sizes. "small" is the pretraining default: 1.14M parameters, 96x96 images in 16x16
#: patches (36 tokens per camera), VLM 128 x 4 layers, expert 64 x 4, SigLIP 96 x 2. Measured on the
#: shared 2-core CPU, batch 16, 1 torch thread: 2.7 steps/s at load ~3.5, 1.0-1.3 steps/s at load ~7
#: (2 threads: 0.35 steps/s). "tiny" is the random test model of :mod:`tarc_vla.tiny`.
SIZES: dict[str, TinyDims] = {
    "small": TinyDims(vlm_width=128, vlm_mlp=256, expert_width=64, expert_mlp=128, depth=4,
                      vision_width=96, vision_mlp=192, vision_depth=2, patch_size=16, image_resolution=96),
    "tiny": TinyDims(),
}

PRETRAINED_DIR = "pretrained_model"
STATE_DIR = "training_state"


@dataclass
class PretrainConfig:
    """Settings of ``tarc-vla pretrain`` (pi0's optimiser presets, learning rate for training from scratch)."""

    dataset: str  # LeRobotDataset folder (e.g. written by ``tarc-vla demos``)
    out: str = "outputs/pi0_small"  # lerobot checkpoint folder; ``--base`` takes it
    size: str = "small"  # key of SIZES
    steps: int = 3000  # optimiser steps
    batch_size: int = 16
    lr: float = 3e-4  # peak lr (pi0's 2.5e-5 is for fine-tuning a pretrained VLM)
    decay_lr: float = 3e-5  # end of the cosine decay
    warmup_steps: int = 100
    save_every: int = 500  # steps between checkpoints (the last step always saves)
    keep_snapshots: bool = False  # also keep every checkpoint's pretrained_model in out/snapshots/<step>/
    log_every: int = 10  # steps between TensorBoard points
    seed: int = 0
    repo_id: str | None = None  # stored dataset repo id (default: read from the folder's name)

    def __post_init__(self):
        validate_config(self)


def validate_config(cfg: PretrainConfig) -> None:
    """ValueError with one line naming the bad value and what is allowed."""
    if cfg.size not in SIZES:
        raise ValueError(f"--size {cfg.size!r} is not one of {', '.join(SIZES)}")
    for name in ("steps", "batch_size", "warmup_steps", "save_every", "log_every"):
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < (0 if name == "warmup_steps" else 1):
            low = ">= 0" if name == "warmup_steps" else "a positive integer"
            raise ValueError(f"--{name.replace('_', '-')} must be {low}, got {v}")
    for name in ("lr", "decay_lr"):
        v = getattr(cfg, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"--{name.replace('_', '-')} must be a finite number > 0, got {v}")
    check_dataset_folder(cfg.dataset)


def check_dataset_folder(path: str) -> Path:
    """The dataset folder must exist and hold lerobot's ``meta/info.json``."""
    root = Path(path).expanduser()
    if not root.is_dir():
        raise ValueError(f"--dataset folder {path} does not exist (write one with `tarc-vla demos --out DIR`)")
    if not (root / "meta" / "info.json").is_file():
        raise ValueError(f"--dataset {path} is not a LeRobotDataset (no meta/info.json in it)")
    return root


# ------------------------------------------------------------------------------------------------
# Data: lerobot's loader -> an in-memory cache at the model's resolution
# ------------------------------------------------------------------------------------------------
@dataclass
class DemoCache:
    """Every frame of the dataset: images uint8 [N, 3, R, R] per camera, state [N, 8], 50-step
    action chunks [N, 50, 7] with their ``action_is_pad`` [N, 50], task strings, episode ids."""

    images: dict[str, torch.Tensor]
    state: torch.Tensor
    action: torch.Tensor
    action_is_pad: torch.Tensor
    task: list[str]
    episode: torch.Tensor
    stats: dict[str, dict[str, torch.Tensor]]  # MEAN_STD stats of state and action (the dataset's)
    fps: int

    def __len__(self) -> int:
        return self.state.shape[0]

    def batch(self, idx: torch.Tensor) -> dict:
        """A training batch in the format pi0's preprocessor takes (images in [0, 1])."""
        out = {k: v[idx].float().div_(255.0) for k, v in self.images.items()}
        out["observation.state"] = self.state[idx]
        out["action"] = self.action[idx]
        out["action_is_pad"] = self.action_is_pad[idx]
        out["task"] = [self.task[i] for i in idx.tolist()]
        return out


def open_dataset(root: str | Path, repo_id: str | None = None, delta_timestamps: dict | None = None):
    """lerobot's ``LeRobotDataset`` on a local folder, checked for the LIBERO features pi0 needs."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    root = check_dataset_folder(str(root))
    repo_id = repo_id or f"local/{root.name}"
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    missing = [k for k in (*LIBERO_IMAGE_KEYS, "observation.state", "action") if k not in meta.features]
    if missing:
        raise ValueError(f"--dataset {root} lacks the LIBERO features {', '.join(missing)} "
                         f"(expected the layout `tarc-vla demos` writes)")
    shapes = {"observation.state": (LIBERO_STATE_DIM,), "action": (LIBERO_ACTION_DIM,)}
    for k, shape in shapes.items():
        if tuple(meta.features[k]["shape"]) != shape:
            raise ValueError(f"--dataset {root}: {k} has shape {tuple(meta.features[k]['shape'])}, expected {shape}")
    return LeRobotDataset(repo_id, root=root, delta_timestamps=delta_timestamps)


def pi0_delta_timestamps(fps: int, chunk_size: int = 50) -> dict:
    """pi0's ``action_delta_indices`` (0..49) as lerobot's delta timestamps."""
    return {"action": [i / fps for i in range(chunk_size)]}


def action_chunks(ds, chunk_size: int = 50) -> tuple[torch.Tensor, torch.Tensor]:
    """Per frame the next ``chunk_size`` actions and ``action_is_pad``, [N, chunk, A] / [N, chunk].

    The rule of lerobot's delta-timestamp loader (``DatasetReader._get_query_indices``): indices
    past the episode's end repeat its last action and are flagged as padding. Computed on the
    action column at once, because the per-item delta query also decodes every queried row's
    images (~0.5 s per item here) although pi0 uses only the current frame's.
    """
    cols = ds.hf_dataset.select_columns(["action", "index", "episode_index"]).with_format("numpy")
    actions = torch.as_tensor(np.stack(cols["action"]), dtype=torch.float32)
    index = torch.as_tensor(np.asarray(cols["index"]), dtype=torch.long)
    ep_of = torch.as_tensor(np.asarray(cols["episode_index"]), dtype=torch.long)
    eps = ds.meta.episodes
    start = torch.as_tensor(np.asarray(eps["dataset_from_index"]), dtype=torch.long)[ep_of]
    end = torch.as_tensor(np.asarray(eps["dataset_to_index"]), dtype=torch.long)[ep_of]
    query = index[:, None] + torch.arange(chunk_size)[None, :]
    pad = query >= end[:, None]
    query = torch.minimum(torch.maximum(query, start[:, None]), end[:, None] - 1)
    row_of = torch.full((int(index.max()) + 1,), -1, dtype=torch.long)
    row_of[index] = torch.arange(index.numel())
    return actions[row_of[query]], pad


def dataset_stats(ds) -> dict[str, dict[str, torch.Tensor]]:
    """The dataset's MEAN_STD normalisation stats of state and action, as float32 tensors."""
    return {k: {s: torch.as_tensor(np.asarray(ds.meta.stats[k][s]), dtype=torch.float32) for s in ("mean", "std")}
            for k in ("observation.state", "action")}


def load_demo_cache(ds, resolution: int, chunk_size: int = 50, progress: bool = True) -> DemoCache:
    """Read every frame once through lerobot's loader; resize images with pi0's ``resize_with_pad``."""
    from lerobot.policies.pi0.modeling_pi0 import resize_with_pad_torch
    from tqdm import tqdm

    loader = torch.utils.data.DataLoader(ds, batch_size=32, shuffle=False, num_workers=0)
    parts: dict[str, list] = {k: [] for k in (*LIBERO_IMAGE_KEYS, "state", "episode")}
    tasks: list[str] = []
    for item in tqdm(loader, desc="read dataset", unit="batch", disable=not progress):
        for k in LIBERO_IMAGE_KEYS:
            img = item[k].permute(0, 2, 3, 1)  # [B, H, W, C], as pi0 resizes
            if img.shape[1:3] != (resolution, resolution):
                img = resize_with_pad_torch(img, resolution, resolution)
            parts[k].append((img.permute(0, 3, 1, 2).clamp(0, 1) * 255).round().to(torch.uint8))
        parts["state"].append(item["observation.state"].float())
        parts["episode"].append(item["episode_index"].long())
        tasks += list(item["task"])
    action, pad = action_chunks(ds, chunk_size)
    return DemoCache(
        images={k: torch.cat(parts[k]) for k in LIBERO_IMAGE_KEYS},
        state=torch.cat(parts["state"]), action=action, action_is_pad=pad, task=tasks,
        episode=torch.cat(parts["episode"]), stats=dataset_stats(ds), fps=int(ds.meta.fps),
    )


# ------------------------------------------------------------------------------------------------
# Model, optimiser, checkpoints
# ------------------------------------------------------------------------------------------------
def build_model(cfg: PretrainConfig, stats: dict):
    """(policy, pre, post, tokenizer): lerobot's PI0Policy at ``cfg.size`` with the dataset's stats,
    and pi0's optimiser/scheduler presets set from ``cfg`` (recorded in its config.json)."""
    from .tiny import build_tiny_pi0

    policy, pre, post, tok = build_tiny_pi0(cfg.seed, SIZES[cfg.size], dataset_stats=stats)
    pc = policy.config
    pc.optimizer_lr, pc.scheduler_decay_lr = cfg.lr, cfg.decay_lr
    pc.scheduler_warmup_steps, pc.scheduler_decay_steps = cfg.warmup_steps, cfg.steps
    return policy, pre, post, tok


def build_optimizer(policy, total_steps: int):
    """pi0's AdamW and cosine-decay-with-warm-up presets (lerobot's own builders)."""
    opt_cfg = policy.config.get_optimizer_preset()
    optimizer = opt_cfg.build([p for p in policy.parameters() if p.requires_grad])
    scheduler = policy.config.get_scheduler_preset().build(optimizer, total_steps)
    return optimizer, scheduler, opt_cfg.grad_clip_norm


def save_checkpoint(out: Path, step: int, policy, pre, post, tok, optimizer, scheduler, sampler: np.random.Generator,
                    cfg: PretrainConfig) -> None:
    """Write ``out/pretrained_model`` + ``out/training_state`` (into a scratch folder, then swap in)."""
    from lerobot.optim.optimizers import save_optimizer_state
    from lerobot.optim.schedulers import save_scheduler_state
    from lerobot.utils.random_utils import save_rng_state

    from .tiny import write_pi0_folder

    tmp = out / ".saving"
    shutil.rmtree(tmp, ignore_errors=True)
    info = {"seed": cfg.seed, "pretrained": {"dataset": str(cfg.dataset), "size": cfg.size, "step": step}}
    write_pi0_folder(tmp / PRETRAINED_DIR, policy, pre, post, tok, SIZES[cfg.size], info)
    state = tmp / STATE_DIR
    state.mkdir(parents=True)
    save_optimizer_state(optimizer, state)
    save_scheduler_state(scheduler, state)
    save_rng_state(state)
    (state / "training_step.json").write_text(json.dumps({"step": step, "sampler": sampler.bit_generator.state}))
    (state / "pretrain_config.json").write_text(json.dumps(asdict(cfg), indent=2))
    if cfg.keep_snapshots:  # a loadable base per checkpoint (--base OUT/snapshots/<step>), to pick one by success
        snap = out / "snapshots" / f"{step:06d}"
        shutil.rmtree(snap, ignore_errors=True)
        shutil.copytree(tmp / PRETRAINED_DIR, snap / PRETRAINED_DIR)
    for name in (PRETRAINED_DIR, STATE_DIR):
        shutil.rmtree(out / name, ignore_errors=True)
        (tmp / name).replace(out / name)
    tmp.rmdir()


def load_weights(policy, folder: Path) -> None:
    """Load ``folder/pretrained_model/model.safetensors`` into a freshly built policy (strict)."""
    from safetensors.torch import load_model

    load_model(policy, str(folder / PRETRAINED_DIR / "model.safetensors"), strict=True)


# ------------------------------------------------------------------------------------------------
# Training loop
# ------------------------------------------------------------------------------------------------
class Pretrainer:
    """Behaviour cloning of pi0 on a LeRobotDataset with pi0's flow-matching loss.

    Data flows one way: dataset -> :class:`DemoCache` -> pi0 preprocessor -> ``PI0Policy.forward``
    -> AdamW -> checkpoint. ``resume=True`` continues ``cfg.out`` from its ``training_state`` (same
    batches, same noise: the run is bit-identical to an uninterrupted one on the same machine).
    """

    def __init__(self, cfg: PretrainConfig, resume: bool = False, progress: bool = True):
        self.cfg, self.progress = cfg, progress
        self.out = Path(cfg.out).expanduser()
        if resume and not (self.out / STATE_DIR / "training_step.json").is_file():
            raise ValueError(f"--resume: no training_state in {self.out} (pretrain without --resume first)")
        if not resume and (self.out / PRETRAINED_DIR).exists():
            raise ValueError(f"--out {self.out} already holds a pretrained_model; use --resume or a new folder")
        torch.manual_seed(cfg.seed)
        ds = open_dataset(cfg.dataset, cfg.repo_id)
        self.data = load_demo_cache(ds, SIZES[cfg.size].image_resolution, 50, progress)  # pi0's chunk of 50
        self.policy, self.pre, self.post, self.tok = build_model(cfg, self.data.stats)
        self.step = 0
        self.sampler = np.random.default_rng(cfg.seed)
        if resume:
            load_weights(self.policy, self.out)
        self.policy.train()
        self.optimizer, self.scheduler, self.grad_clip = build_optimizer(self.policy, cfg.steps)
        self.history: list[dict] = []
        if resume:
            self._load_state()

    def _load_state(self) -> None:
        from lerobot.optim.optimizers import load_optimizer_state
        from lerobot.optim.schedulers import load_scheduler_state
        from lerobot.utils.random_utils import load_rng_state

        state = self.out / STATE_DIR
        self.optimizer = load_optimizer_state(self.optimizer, state)
        self.scheduler = load_scheduler_state(self.scheduler, state)
        load_rng_state(state)
        saved = json.loads((state / "training_step.json").read_text())
        self.step = int(saved["step"])
        self.sampler.bit_generator.state = saved["sampler"]
        log = self.out / "pretrain_log.json"
        if log.is_file():
            self.history = [h for h in json.loads(log.read_text())["history"] if h["step"] <= self.step]

    def train_step(self) -> float:
        """One AdamW step on a random batch; returns the flow-matching loss."""
        idx = torch.from_numpy(self.sampler.integers(len(self.data), size=self.cfg.batch_size))
        batch = self.pre(self.data.batch(idx))
        loss, _ = self.policy.forward(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        self.step += 1
        self._last_grad_norm = float(grad_norm)
        return float(loss.detach())

    @torch.no_grad()
    def eval_loss(self, n_batches: int = 4, seed: int = 1234) -> float:
        """Flow-matching loss on fixed batches with fixed noise and time (a comparable number)."""
        was_training = self.policy.training
        self.policy.eval()
        g = np.random.default_rng(seed)
        losses = []
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            for _ in range(n_batches):
                idx = torch.from_numpy(g.integers(len(self.data), size=self.cfg.batch_size))
                losses.append(float(self.policy.forward(self.pre(self.data.batch(idx)))[0]))
        self.policy.train(was_training)
        return float(np.mean(losses))

    def train(self, until: int | None = None) -> dict:
        """Run to ``cfg.steps`` (or stop at step ``until``, saved there) with a progress bar,
        TensorBoard and checkpoints; returns the log. The cosine schedule spans ``cfg.steps``, so
        a resumed run with a larger ``--steps`` stretches the remaining decay."""
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        cfg = self.cfg
        self.out.mkdir(parents=True, exist_ok=True)
        writer = SummaryWriter(str(self.out / "tensorboard"))
        bar = tqdm(total=cfg.steps, initial=self.step, desc="pretrain pi0", unit="step", disable=not self.progress)
        t0, s0, window = time.perf_counter(), self.step, []
        try:
            stop = cfg.steps if until is None else min(until, cfg.steps)
            while self.step < stop:
                window.append(self.train_step())
                bar.update()
                if self.step % cfg.log_every == 0 or self.step == stop:
                    rate = (self.step - s0) / max(time.perf_counter() - t0, 1e-9)
                    rec = {"step": self.step, "loss": float(np.mean(window)), "lr": self.scheduler.get_last_lr()[0],
                           "grad_norm": self._last_grad_norm, "steps_per_s": rate}
                    self.history.append(rec)
                    for k in ("loss", "lr", "grad_norm", "steps_per_s"):
                        writer.add_scalar(f"pretrain/{k}", rec[k], self.step)
                    bar.set_postfix(loss=f"{rec['loss']:.4f}", sps=f"{rate:.2f}")
                    window = []
                if self.step % cfg.save_every == 0 or self.step == stop:
                    self.save()
        finally:
            bar.close()
            writer.close()
        return self.log()

    def log(self) -> dict:
        n = len(self.data)
        return {"steps": self.step, "frames": n, "episodes": int(self.data.episode.unique().numel()),
                "parameters": sum(p.numel() for p in self.policy.parameters()), "size": self.cfg.size,
                "dims": asdict(SIZES[self.cfg.size]), "config": asdict(self.cfg), "history": self.history}

    def save(self) -> None:
        save_checkpoint(self.out, self.step, self.policy, self.pre, self.post, self.tok, self.optimizer,
                        self.scheduler, self.sampler, self.cfg)
        (self.out / "pretrain_log.json").write_text(json.dumps(self.log(), indent=2))


# ------------------------------------------------------------------------------------------------
# Base success rate with i.i.d. noise
# ------------------------------------------------------------------------------------------------
BASE_NOISES = {"iid": "iid N(0,1) [50, 32] per query", "zero": "all-zero [50, 32] (deterministic)"}


@dataclass
class BaseEvalConfig:
    """Rollouts of the unsteered base: i.i.d. N(0, 1) noise [50, 32] per query (``noise="iid"``, how
    pi0 is sampled) or the all-zero noise (``"zero"``: the deterministic reference a steering policy
    starts from, since an untrained actor's mean steers near 0), ``length`` actions executed per
    chunk (default 20 = the paper's QF = 20 baseline), episodes from official init states
    ``first_init_state + e``."""

    suite: str = "libero_90"
    task: int = 57
    episodes: int = 10
    length: int = 20
    seed: int = 0
    envs: int = 1
    first_init_state: int = 0
    noise: str = "iid"  # "iid" | "zero"


@torch.no_grad()
def evaluate_base(backbone, cfg: BaseEvalConfig, progress: bool = True) -> dict:
    """Success rate of ``backbone`` (a :class:`Pi0Backbone`) on LIBERO with i.i.d. noise."""
    from tqdm import tqdm

    from .libero_env import LiberoVecEnv

    if not 1 <= cfg.length <= backbone.chunk_size:
        raise ValueError(f"--eval-length {cfg.length} is outside [1, {backbone.chunk_size}]")
    if cfg.noise not in BASE_NOISES:
        raise ValueError(f"--noise {cfg.noise!r} is not one of {', '.join(BASE_NOISES)}")
    n = min(cfg.envs, cfg.episodes)
    env = LiberoVecEnv(cfg.suite, cfg.task, num_envs=n, seed=cfg.seed)
    g = torch.Generator().manual_seed(cfg.seed)
    episodes, next_ep = [], 0
    try:
        starts = [(cfg.first_init_state + e) % env.n_init_states for e in range(n)]
        obs = env.reset(list(range(n)), init_states=starts)
        next_ep = n
        running = np.ones(n, dtype=bool)
        calls = np.zeros(n, dtype=np.int64)
        bar = tqdm(total=cfg.episodes, desc="base eval", unit="ep", disable=not progress)
        while running.any():
            noise = torch.randn(n, backbone.chunk_size, backbone.noise_dim, generator=g)
            if cfg.noise == "zero":
                noise = torch.zeros_like(noise)
            chunk = backbone.sample_chunk(obs, noise)
            res = env.run_chunks(chunk, np.full(n, cfg.length), running.copy())
            calls[running] += 1
            obs = res.obs
            for i in np.flatnonzero(running & (res.terminated | res.truncated)):
                episodes.append({"success": bool(res.success[i]), "env_steps": int(res.episode_steps[i]),
                                 "pi0_calls": int(calls[i]), "init_state": int(env.init_state_ids[i])})
                bar.update()
                if next_ep < cfg.episodes:
                    obs = env.reset([int(i)], init_states=[(cfg.first_init_state + next_ep) % env.n_init_states])
                    next_ep += 1
                    calls[i] = 0
                else:
                    running[i] = False
        bar.close()
    finally:
        env.close()
    succ = [e["success"] for e in episodes]
    return {"success_rate": float(np.mean(succ)), "episodes": len(episodes), "length": cfg.length,
            "noise": BASE_NOISES[cfg.noise], "seed": cfg.seed, "per_episode": episodes}


def evaluate_base_seeds(backbone, cfg: BaseEvalConfig, seeds, progress: bool = True) -> dict:
    """:func:`evaluate_base` once per noise seed on the same init states; the per-seed success rates,
    their mean and bootstrap CI (the seed is the unit, as in the study)."""
    from tarc_core.stats import bootstrap_ci

    runs = [evaluate_base(backbone, replace(cfg, seed=int(s)), progress) for s in seeds]
    rates = [r["success_rate"] for r in runs]
    ci = [float(x) for x in bootstrap_ci(rates)] if len(rates) >= 2 else [None, None]  # no CI from one seed
    return {"success_rate": float(np.mean(rates)), "success_rate_ci": ci,
            "per_seed": {str(s): r["success_rate"] for s, r in zip(seeds, runs)}, "seeds": [int(s) for s in seeds],
            "episodes_per_seed": cfg.episodes, "length": cfg.length, "first_init_state": cfg.first_init_state,
            "noise": runs[0]["noise"], "runs": runs}
