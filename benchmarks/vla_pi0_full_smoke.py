"""Full-size pi0 smoke run on the CPU: random weights, bf16, real LIBERO task 57 (not in CI).

Builds lerobot's full ``PI0Policy`` (PaliGemma 2B + Gemma 300M expert + SigLIP, ~4B parameters)
with random weights -- the real checkpoint needs the Hub -- and the LIBERO features, wraps it in
``tarc_vla.backbone.pi0.Pi0Backbone`` (the tiny model's local tokenizer stands in for PaliGemma's, which
is on the Hub), then measures time and memory per query and, through tarc_vla's real trainer,
runs one training decision and one evaluation episode. Needs ~10 GiB RAM (bf16) and ~5-10 min.

    python benchmarks/vla_pi0_full_smoke.py [--dtype bfloat16] [--queries 3] [--no-trainer]

Writes benchmarks/results/vla_pi0_full_smoke.json (read by benchmarks/vla_speed.py).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import torch


def _rss_gib() -> dict[str, float]:
    """Resident and peak resident memory of this process (Linux /proc), GiB."""
    out = {}
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(("VmRSS:", "VmHWM:")):
                key, kib = line.split()[:2]
                out["rss_gib" if key == "VmRSS:" else "peak_rss_gib"] = int(kib) / 2**20
    return out


def _eval_summary(entry: dict) -> dict:
    """The evaluation's scalars and statistics (no per-episode lists, no machine paths)."""
    drop = {"checkpoint", "per_episode", "videos", "env_steps", "decisions"}  # the last two: training counters
    return {k: v for k, v in entry.items() if k not in drop and not isinstance(v, list)}


def build_full_backbone(dtype: str, seed: int = 0, tiny: bool = False):
    """lerobot's full-size pi0 (random init, built directly in ``dtype`` to halve the peak) + processors.

    ``tiny=True`` builds the same thing with tarc_vla.backbone.tiny's sizes: a one-minute check of this script.
    """
    from lerobot.policies.pi0 import PI0Policy

    from tarc_vla.backbone.pi0 import Pi0Backbone
    from tarc_vla.backbone.tiny import TinyDims, build_tokenizer, libero_dataset_stats, libero_pi0_config, libero_task_strings
    from tarc_vla.backbone.tiny import pi0_processors_with_tokenizer, tiny_dims

    config = libero_pi0_config("cpu", dtype)
    torch.manual_seed(seed)
    default = torch.get_default_dtype()
    torch.set_default_dtype(torch.bfloat16 if dtype == "bfloat16" else torch.float32)
    try:
        sizes = tiny_dims(TinyDims()) if tiny else contextlib.nullcontext()
        with sizes, contextlib.redirect_stdout(io.StringIO()):
            policy = PI0Policy(config)  # PaliGemmaWithExpertModel restores float32 where lerobot keeps it
    finally:
        torch.set_default_dtype(default)
    for name, module in policy.model.named_children():  # lerobot keeps the projections in float32
        if name != "paligemma_with_expert":
            module.float()
    tokenizer = build_tokenizer(libero_task_strings(), TinyDims().vocab_size)
    pre, post = pi0_processors_with_tokenizer(config, tokenizer, libero_dataset_stats())
    return Pi0Backbone(policy, pre, post, base=f"random full-size pi0 ({dtype})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dtype", default="bfloat16", choices=("bfloat16", "float32"))
    parser.add_argument("--queries", type=int, default=3, help="timed pi0 passes at batch 1 (default 3)")
    parser.add_argument("--no-trainer", action="store_true", help="skip the training decision + eval episode")
    parser.add_argument("--check-with-tiny-sizes", action="store_true",
                        help="run the script with the tiny pi0's sizes (checks the pipeline; writes *_check.json)")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    args = parser.parse_args(argv)
    if args.queries < 1:
        parser.error(f"--queries must be >= 1, got {args.queries}")
    if args.threads is not None:
        if args.threads < 1:
            parser.error(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    result: dict = {"benchmark": "vla_pi0_full_smoke", "dtype": args.dtype, "cpus": os.cpu_count(),
                    "torch_threads": torch.get_num_threads(), "loadavg_start": os.getloadavg(),
                    "sizes": "tiny (pipeline check)" if args.check_with_tiny_sizes else "full", "complete": False}
    name = "vla_pi0_full_smoke_check.json" if args.check_with_tiny_sizes else "vla_pi0_full_smoke.json"

    def save() -> None:  # after every stage: a run cut short still leaves its measurements
        result["loadavg_now"] = os.getloadavg()
        (args.out / name).write_text(json.dumps(result, indent=2, default=str))

    t0 = time.perf_counter()
    backbone = build_full_backbone(args.dtype, tiny=args.check_with_tiny_sizes)
    result["build_s"] = time.perf_counter() - t0
    result["parameters"] = backbone.count_parameters()
    result["after_build"] = _rss_gib()
    print(f"built full pi0: {result['parameters'] / 1e9:.2f}B parameters in {result['build_s']:.0f} s, "
          f"{result['after_build']['rss_gib']:.1f} GiB resident", flush=True)
    save()

    from tarc_vla.env.libero_env import LiberoVecEnv

    env = LiberoVecEnv(num_envs=1, seed=0)
    obs = env.reset()
    times = []
    for q in range(args.queries):
        t = time.perf_counter()
        chunk = backbone.sample_chunk(obs, torch.randn(1, backbone.noise_dim, generator=torch.Generator().manual_seed(q)))
        times.append(time.perf_counter() - t)
        print(f"query {q}: {times[-1]:.2f} s", flush=True)
        result["seconds_per_query"] = times
        save()
    t = time.perf_counter()
    backbone.prefix_features(obs)
    result["prefix_features_s"] = time.perf_counter() - t
    t = time.perf_counter()
    hold = env.run_chunks(chunk.numpy(), [20], [True])
    result["hold_L20_s"] = time.perf_counter() - t
    result.update(seconds_per_query=times, seconds_per_query_median=statistics.median(times),
                  chunk_shape=list(chunk.shape), chunk_finite=bool(torch.isfinite(chunk).all()),
                  hold_steps=int(hold.steps[0]), after_queries=_rss_gib())
    save()

    if not args.no_trainer:
        from tarc_vla.policy.configuration_tarc import TarcConfig
        from tarc_vla.training.config import TrainConfig
        from tarc_vla.training.trainer import Trainer

        with tempfile.TemporaryDirectory(prefix="tarc_full_smoke_") as tmp:
            cfg = TrainConfig(steps=1, eval_every=1, eval_episodes=1, out=tmp, policy=TarcConfig(base="tiny", device="cpu"))
            trainer = Trainer(cfg, env=env, backbone=backbone)  # the full pi0 drives every query
            calls0 = backbone.calls
            t = time.perf_counter()
            history = trainer.train()  # one decision round, then a checkpoint + one eval episode
            result["trainer"] = {
                "wall_s": time.perf_counter() - t,
                "decisions": trainer.decisions,
                "train_env_steps": trainer.env_steps,
                "pi0_calls": backbone.calls - calls0,
                "eval": _eval_summary(history[-1]) if history else None,
            }
            print(f"trainer: {trainer.decisions} decision(s), then eval: {result['trainer']['eval']}", flush=True)
    env.close()
    result["peak"] = _rss_gib()
    result["complete"] = True
    save()
    print(f"median {result['seconds_per_query_median']:.2f} s per query ({args.dtype}), "
          f"peak {result['peak']['peak_rss_gib']:.1f} GiB; wrote {args.out / name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
