"""The PPO checkpoint file: one ``torch.save`` of the whole training state, written atomically.

``checkpoint.pt`` holds the format tag, the ``PPOConfig``, the network arguments, the networks and
optimiser, the dual variable, counters, history, every RNG state, the current observations and the
env's own ``state_dict`` (wrapper and simulator), so that a resumed run continues bit for bit.
Checkpoints of the previous format (``tarc-ppo-v1``: the env's state under ``"__state_dict__"`` and
a query cost in the wrapper's state) are read and upgraded on load.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from tarc_core.modules import ActorCritic
from tarc_core.ppo.algorithm import PPOConfig

__all__ = ["CHECKPOINT_NAME", "FORMAT", "save_checkpoint", "read_checkpoint", "load_policy"]

CHECKPOINT_NAME = "checkpoint.pt"
FORMAT = "tarc-ppo-v2"
_PREVIOUS = "tarc-ppo-v1"


def save_checkpoint(state: dict, path: str | os.PathLike) -> Path:
    """Write ``state`` to ``path`` through a temporary file, so a crash never leaves half a checkpoint."""
    path = Path(path).expanduser()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)
    return path


def read_checkpoint(path: str | os.PathLike) -> dict:
    """Read a checkpoint file or a run directory's ``checkpoint.pt`` (a one-line error if absent or foreign)."""
    path = Path(path).expanduser()
    if path.is_dir():
        path = path / CHECKPOINT_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    # RNG states must stay CPU byte tensors; the loaders move everything else to the device
    state = torch.load(path, map_location="cpu", weights_only=True)
    found = state.get("format") if isinstance(state, dict) else type(state).__name__
    if found == _PREVIOUS:
        return _upgrade(state, path)
    if found != FORMAT:
        raise ValueError(f"{path} is not a {FORMAT} checkpoint (format {found!r})")
    return state


def _upgrade(state: dict, path: Path) -> dict:
    """v1 -> v2: the env's own state_dict replaces the snapshot; the wrapper's cost is dropped (the
    learner holds c now). Networks, optimiser, config and history are unchanged."""
    env = state["env"]
    if "__state_dict__" not in env:
        raise ValueError(f"{path}: this {_PREVIOUS} checkpoint's env had no state_dict; it can be evaluated with "
                         "load_policy but not resumed")
    wrapper = {k: v for k, v in state["wrapper"].items() if k != "cost"}
    return {**state, "format": FORMAT, "env": env["__state_dict__"], "wrapper": wrapper}


def load_policy(path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[ActorCritic, PPOConfig]:
    """The trained ``ActorCritic`` (eval mode, normalisers included) and its config from a checkpoint
    (file or run directory). ``policy.act(obs)`` -> (u, duration)."""
    state = read_checkpoint(path)
    policy = ActorCritic(**state["model_args"]).to(device)
    policy.load_state_dict(state["policy"])
    policy.eval()
    return policy, PPOConfig.from_dict(state["config"])
