"""Deploy a trained Go1 policy: one ONNX graph from observation to (action, hold), for ``onnxruntime``.

``tarc go1 export --checkpoint RUN --out policy.onnx`` writes the deterministic policy the robot
runs, with everything between the sensors' observation and the motor command inside the graph:

* input ``obs`` ``[B, obs_dim]`` float32: the 48-D actor observation, followed by the episode time
  t / T where the run's policy reads it (TARC);
* the observation normaliser (the running mean and std frozen at the checkpoint, clipped to +-10);
* the actor MLP; output ``action`` ``[B, 12]`` float32, the Gaussian head's mean clipped to [-1, 1]
  (motor targets ``q* = q_default + 0.5 action``);
* the hold head; output ``hold`` ``[B]`` int64, the most probable duration in 1..i control steps
  (a fixed-rate policy, or a TARC-i with its hold pinned, has no hold head: the output is constantly 1,
  and the metadata's ``fixed_hold`` says how many control steps to hold each action).

The graph is ``ActorCritic.act(obs, deterministic=True)`` traced (TorchScript exporter,
``dynamo=False``: it needs no ``onnxscript``), so it computes what the torch policy computes; the
export is checked in ``onnxruntime`` against torch on random observations before it is reported.
The model's metadata records the run's label, the control period, the largest hold and the
action mapping. :func:`time_per_query` measures one batch-1 query in ``onnxruntime``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from tarc_core.modules import ActorCritic
from tarc_core.settings import int_at_least, setting

__all__ = ["OPSET", "DeployedPolicy", "export_onnx", "check_onnx", "time_per_query", "Go1ExportOptions",
           "run_export"]

OPSET = 17
"""ONNX opset of the exported graph (onnxruntime >= 1.18 runs it)."""
_ACTION_DIM = 12


class DeployedPolicy(nn.Module):
    """The deterministic deployment policy of an ``ActorCritic``: obs -> (action in [-1, 1], hold int64)."""

    def __init__(self, policy: ActorCritic):
        super().__init__()
        self.policy = policy.eval()

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        action, hold = self.policy.act(obs, deterministic=True)
        return action, hold.to(torch.int64)


def export_onnx(policy: ActorCritic, path: str | Path, metadata: dict[str, Any] | None = None,
                opset: int = OPSET) -> Path:
    """Write ``policy``'s deployment graph (module docstring) to ``path``, batch size dynamic, with
    ``metadata`` (JSON-encoded values) in the model's metadata properties."""
    import onnx

    if policy.action_dim != _ACTION_DIM:
        raise ValueError(f"a Go1 policy has {_ACTION_DIM} actions, this checkpoint's has {policy.action_dim}")
    path = Path(path).expanduser()
    if path.suffix != ".onnx":
        raise ValueError(f"--out must be a .onnx file, got {str(path)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    module = DeployedPolicy(policy).cpu()
    example = torch.zeros(2, policy.obs_dim)
    torch.onnx.export(module, (example,), str(path), dynamo=False, opset_version=opset, input_names=["obs"],
                      output_names=["action", "hold"],
                      dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}, "hold": {0: "batch"}})
    model = onnx.load(str(path))
    for key, value in (metadata or {}).items():
        prop = model.metadata_props.add()
        prop.key, prop.value = str(key), json.dumps(value)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def _session(path: str | Path, threads: int = 1):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = int(threads)
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])


def check_onnx(path: str | Path, policy: ActorCritic, num_obs: int = 256, seed: int = 0,
               scale: float = 3.0) -> dict[str, float]:
    """Run the exported graph in ``onnxruntime`` and torch's ``act`` on the same ``num_obs`` random
    observations (the normaliser's mean +- ``scale`` std, so some clip); returns the largest action
    difference and the fraction of equal holds."""
    g = torch.Generator().manual_seed(seed)
    norm = policy.obs_norm
    fitted = norm.enabled and float(norm.count) > 0
    mean = norm.mean.float() if fitted else torch.zeros(policy.obs_dim)
    std = torch.sqrt(norm.var + norm.eps).float() if fitted else torch.ones(policy.obs_dim)
    obs = mean + scale * std * torch.randn(num_obs, policy.obs_dim, generator=g)
    action_t, hold_t = policy.act(obs, deterministic=True)
    action_o, hold_o = _session(path).run(["action", "hold"], {"obs": obs.numpy()})
    if hold_o.dtype != np.int64 or hold_o.shape != (num_obs,) or action_o.shape != (num_obs, policy.action_dim):
        raise RuntimeError(f"exported graph returned action {action_o.shape} {action_o.dtype}, hold "
                           f"{hold_o.shape} {hold_o.dtype}; expected ({num_obs}, {policy.action_dim}) float32, "
                           f"({num_obs},) int64")
    return {"max_abs_action_diff": float(np.abs(action_o - action_t.numpy()).max()),
            "hold_agreement": float((hold_o == hold_t.numpy()).mean()), "observations": num_obs}


def time_per_query(path: str | Path, repeats: int = 2000, warmup: int = 100, threads: int = 1,
                   seed: int = 0) -> dict[str, float]:
    """Wall-clock of one batch-1 query of the exported graph in ``onnxruntime`` (``threads`` intra-op
    threads), over ``repeats`` queries after ``warmup``: mean and median in microseconds."""
    sess = _session(path, threads)
    dim = sess.get_inputs()[0].shape[1]
    obs = np.random.default_rng(seed).standard_normal((repeats + warmup, 1, dim)).astype(np.float32)
    for i in range(warmup):
        sess.run(None, {"obs": obs[i]})
    times = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        sess.run(None, {"obs": obs[warmup + i]})
        times[i] = time.perf_counter() - t0
    return {"mean_us": float(1e6 * times.mean()), "median_us": float(1e6 * np.median(times)),
            "p99_us": float(1e6 * np.quantile(times, 0.99)), "repeats": repeats, "threads": threads}


@dataclass
class Go1ExportOptions:
    """``tarc go1 export`` flags."""

    checkpoint: str = setting(help="run directory of `tarc go1 train` or its checkpoint.pt")
    out: str | None = setting(None, "the .onnx file to write (default: <run>/policy.onnx)")
    opset: int = setting(OPSET, f"ONNX opset (default: {OPSET})", parse=int_at_least("opset", 13))


def run_export(opts: Go1ExportOptions) -> str:
    """``tarc go1 export``: write the ONNX policy, check it against torch, return the summary line."""
    from robots.common.run import open_run
    from robots.go1.config import Go1TrainConfig
    from robots.go1.sim import ACTION_SCALE, CTRL_DT, DEFAULT_POSE
    from robots.go1.task import ACTOR_OBS_DIM
    from tarc_core.ppo import load_policy

    run, ckpt, cfg = open_run(opts.checkpoint, Go1TrainConfig)
    policy, _ = load_policy(ckpt)
    if policy.obs_dim not in (ACTOR_OBS_DIM, ACTOR_OBS_DIM + 1):
        raise ValueError(f"{ckpt}: policy input has {policy.obs_dim} dims; a Go1 policy reads "
                         f"{ACTOR_OBS_DIM} (+1 with the time feature)")
    out = Path(opts.out).expanduser() if opts.out else run / "policy.onnx"
    meta = {"label": cfg.label, "checkpoint": ckpt.name, "obs_dim": policy.obs_dim,
            "time_feature": policy.obs_dim == ACTOR_OBS_DIM + 1, "max_hold": policy.num_durations,
            "fixed_hold": cfg.fixed_hold,
            "ctrl_dt": CTRL_DT, "action_scale": ACTION_SCALE, "default_pose": DEFAULT_POSE.tolist()}
    export_onnx(policy, out, meta, opset=opts.opset)
    check = check_onnx(out, policy)
    if check["max_abs_action_diff"] > 1e-5 or check["hold_agreement"] < 1.0:
        raise RuntimeError(f"{out}: onnxruntime disagrees with torch ({check})")
    q = time_per_query(out, repeats=500)
    return (f"{cfg.label} -> {out} (obs [B, {policy.obs_dim}] -> action [B, 12], hold [B] in "
            f"1..{policy.num_durations}); onnxruntime matches torch (max |d action| "
            f"{check['max_abs_action_diff']:.1e}); {q['median_us']:.0f} us per batch-1 query")
