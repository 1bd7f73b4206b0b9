"""Checkpoints of a TARC run in lerobot's layout, written and read with lerobot's own helpers.

``<out>/checkpoints/<env_steps>/`` (``lerobot.common.train_utils.get_step_checkpoint_dir``)
    ``pretrained_model/``  lerobot policy folder: ``config.json`` (TarcConfig, type "tarc"),
        ``model.safetensors`` (steering actor + critic), ``policy_preprocessor.json`` /
        ``policy_postprocessor.json``, ``train_config.json`` (the run's nested TrainConfig). This
        folder is what ``lerobot-eval --policy.path=...`` and ``TarcPolicy.from_pretrained`` load.
    ``training_state/``  lerobot's ``save_training_state``: ``training_step.json`` (env steps),
        ``rng_state.safetensors`` (python, numpy, torch), one folder per SAC optimiser
        (``actor/``, ``critic/``, ``temperature/``, lerobot's optimiser files); and beyond what lerobot
        keeps: ``sac.safetensors`` (target critic, temperature, update generator and count),
        ``replay.safetensors`` (the replay buffer and its sampler), ``generators.safetensors``
        (exploration and augmentation generators), ``trainer_state.json`` (counters, lambda,
        env reset counters, evaluations so far; written last, it marks the checkpoint complete).
    ``eval_info.json``  the evaluation of this checkpoint (``tarc_vla.training.evaluation``).
``<out>/checkpoints/last``  lerobot's link to the newest complete checkpoint (set after it is written).

Only the newest checkpoint keeps ``training_state/`` (a resume needs nothing older, and the replay
buffer is the bulk of it); every checkpoint keeps its policy and its evaluation. Tensors go to
safetensors and plain data to JSON: no pickles.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import torch
from lerobot.utils.constants import CHECKPOINTS_DIR, LAST_CHECKPOINT_LINK, PRETRAINED_MODEL_DIR, TRAINING_STATE_DIR
from safetensors.torch import load_file, save_file

__all__ = ["TRAINER_STATE", "save_checkpoint", "load_checkpoint", "checkpoint_dir", "latest_checkpoint", "resume_checkpoint",
           "resolve_pretrained"]

TRAINER_STATE = "trainer_state.json"
TRAIN_CONFIG = "train_config.json"


def checkpoint_dir(out: Path, total_steps: int, env_steps: int) -> Path:
    """``<out>/checkpoints/<env_steps>`` in lerobot's step naming."""
    from lerobot.common.train_utils import get_step_checkpoint_dir

    return get_step_checkpoint_dir(Path(out), total_steps, env_steps)


def _complete(ckpt: Path) -> bool:
    return (ckpt / TRAINING_STATE_DIR / TRAINER_STATE).is_file()


def latest_checkpoint(out: Path) -> Path | None:
    """The newest complete checkpoint of a run folder (``checkpoints/last``), or None."""
    last = Path(out) / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK
    if last.is_dir() and _complete(last):
        return last.resolve()
    return None


def resume_checkpoint(out: Path) -> Path:
    """The checkpoint a ``--resume`` of run folder ``out`` continues from (one-line error if none)."""
    ckpt = latest_checkpoint(out)
    if ckpt is None:
        raise ValueError(f"--resume: no checkpoint in {Path(out) / CHECKPOINTS_DIR} (train without --resume first)")
    return ckpt


def save_checkpoint(ckpt: Path, *, env_steps: int, policy, processors, train_config: dict, sac, replay,
                    generators: dict[str, torch.Generator], state: dict) -> None:
    """Write a complete checkpoint (layout in the module doc), point ``last`` at it, and drop the
    ``training_state/`` of every older checkpoint."""
    from lerobot.common.train_utils import save_training_state, update_last_checkpoint

    if ckpt.exists() and not _complete(ckpt):  # left half-written by a crash: written again
        shutil.rmtree(ckpt)
    pm = ckpt / PRETRAINED_MODEL_DIR
    policy.save_pretrained(pm)
    for processor in processors:
        processor.save_pretrained(pm)
    (pm / TRAIN_CONFIG).write_text(json.dumps(train_config, indent=2))
    save_training_state(ckpt, env_steps, optimizer=sac.optimizers)
    ts = ckpt / TRAINING_STATE_DIR
    save_file(sac.training_state(), str(ts / "sac.safetensors"))
    save_file(replay.state_dict(), str(ts / "replay.safetensors"))
    save_file({k: g.get_state() for k, g in generators.items()}, str(ts / "generators.safetensors"))
    (ts / TRAINER_STATE).write_text(json.dumps(state, indent=2))  # written last: marks completeness
    update_last_checkpoint(ckpt)
    for other in ckpt.parent.iterdir():
        if other.is_dir() and not other.is_symlink() and other.name != ckpt.name and (other / TRAINING_STATE_DIR).is_dir():
            shutil.rmtree(other / TRAINING_STATE_DIR)


def load_checkpoint(ckpt: Path, *, policy, sac, replay, generators: dict[str, torch.Generator]) -> dict:
    """Restore what :func:`save_checkpoint` wrote (weights, optimisers, RNGs, replay, generators) and
    return the trainer's state dict."""
    from lerobot.common.train_utils import load_training_state
    from safetensors.torch import load_model

    pm, ts = ckpt / PRETRAINED_MODEL_DIR, ckpt / TRAINING_STATE_DIR
    load_model(policy, str(pm / "model.safetensors"), device=str(next(policy.parameters()).device))
    load_training_state(ckpt, sac.optimizers, None)
    sac.load_training_state(load_file(str(ts / "sac.safetensors")))
    replay.load_state_dict(load_file(str(ts / "replay.safetensors")))
    for k, state in load_file(str(ts / "generators.safetensors")).items():
        generators[k].set_state(state)
    return json.loads((ts / TRAINER_STATE).read_text())


def resolve_pretrained(path: Path) -> Path:
    """A checkpoint folder, its ``pretrained_model/`` or a run folder -> the ``pretrained_model`` folder.

    Raises FileNotFoundError (one line) when there is none.
    """
    path = Path(path).expanduser()
    if not path.exists():
        raise FileNotFoundError(f"checkpoint folder {path} does not exist")
    for cand in (path, path / PRETRAINED_MODEL_DIR):
        if (cand / "config.json").is_file() and (cand / "model.safetensors").is_file():
            return cand
    latest = latest_checkpoint(path)
    if latest is not None:
        return latest / PRETRAINED_MODEL_DIR
    raise FileNotFoundError(
        f"{path} is not a TARC checkpoint (no pretrained_model/config.json + model.safetensors in it)"
    )
