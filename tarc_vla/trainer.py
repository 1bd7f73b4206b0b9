"""SAC on TARC's semi-Markov decision problem with a frozen pi0 on LIBERO.

Data flows one way: ``LiberoVecEnv`` (holds, render at decisions) -> steering observation ->
``TarcPolicy`` (noise + chunk length L) -> ``Pi0Backbone.sample_chunk`` (one pi0 pass for all envs
at their decision point) -> the hold -> the decision transition ``(s, a, R, k, terminated, s')``
in ``tarc_core.replay`` -> ``tarc_core.sac`` updates -> checkpoints + evaluation + TensorBoard.

Per-decision reward (eq. 3 = Proposition 1, computed by ``tarc_core.smdp.decision_rewards``):
``R = sum_{j<k} gamma^j r_j - c`` with the env's ``r = -1`` per step until success (0 at the
success step, terminal; the step cap is a timeout, not terminal); the TD target discounts the
next decision by ``gamma^k`` (``tarc_core.smdp.td_target``), gamma = 0.999 per env step. The
replay keeps the unpenalised part ``sum_{j<k} gamma^j r_j`` and ``-c`` is applied to every sampled
batch (a decision is exactly one query), so with a hard budget all stored transitions are priced
at the current lambda rather than at the lambda of the round that collected them.

Modes, all on this one code path (they only change L's source and c):

* soft cost (default, ``c = 20``): adaptive L in [l_min, l_max], fixed c;
* hard budget ``budget = K``: adaptive L, c = lambda updated by dual ascent (eq. 4,
  ``tarc_core.lagrangian.DualAscent``) from the discounted query ratio of the most recent
  decisions (``tarc_core.smdp.decision_query_ratio``), once per decision round;
* fixed query frequency ``qf = N``: L = N, no chunk-length head (the DSRL baseline with TARC's reward);
* plain DSRL ``dsrl = True``: L = qf (default 20) and DSRL's own reward, -1 per query and 0 at
  the success query (``reward = "query"``), with c = 0 unless given.

Several envs run at once: every round, all envs sit at a decision point, one pi0 pass serves them
all, and envs whose hold ends early (shorter L, success) wait for the others at no cost to their
dynamics (``LiberoVecEnv.run_chunks``); the achieved pi0 batch size is logged.

Checkpoints are written every ``eval_every`` env steps (and at the end), each one evaluated
(``tarc_vla.evaluation``) on the training envs (or on ``eval_envs`` separate ones), always on the
same init states. At a checkpoint the training envs are reset, so a resume continues from
exactly the state the uninterrupted run is in: networks, Adam states, temperature, target critic,
the replay buffer, lambda, every random generator and the envs' init-state counters are restored
(``tarc_vla.checkpoint``); only work after the newest checkpoint is redone. A checkpoint whose
evaluation was cut is evaluated first on resume, and the training wall-clock time (``wall_time_s``,
evaluations included) is summed over the sessions of a resumed run.
"""

from __future__ import annotations

import collections
import json
import logging
import random
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch

from tarc_core.lagrangian import DualAscent
from tarc_core.replay import ReplayBuffer
from tarc_core.sac import SAC, SACConfig
from tarc_core.smdp import decision_query_ratio, decision_rewards

from . import checkpoint as ckpt_io
from .configuration_tarc import DEFAULT_BASE_ID, ENCODERS, NOISE_SHAPES, TarcConfig
from .evaluation import evaluate
from .modeling_tarc import TarcPolicy, augment_images, steering_obs_spec, steering_observation
from .processor_tarc import make_tarc_pre_post_processors
from .validation import check_budget, check_cost, check_lengths, check_positive_int, check_qf, check_task

__all__ = ["TrainConfig", "Trainer", "semi_markov_transition"]

log = logging.getLogger(__name__)

PAPER_COST = 20.0  # the paper's query cost c on LIBERO (section 4)
DSRL_QF = 20  # DSRL's fixed query frequency


@dataclass
class TrainConfig:
    """A TARC run. Defaults = the paper's LIBERO experiment (libero_90 task 57, c = 20, L in [5, 50])
    with DSRL's SAC settings (``sac``)."""

    suite: str = "libero_90"
    task: int = 57
    base: str = DEFAULT_BASE_ID  # pi0: Hub id, local lerobot folder, or "tiny" (tests / smoke runs)
    base_dtype: str = "float32"
    device: str = "auto"  # "auto": cuda when available, else cpu
    cost: float | None = None  # query cost c; None -> 20 (paper), 0 with dsrl
    budget: float | None = None  # hard budget K in (0, 1] -> dual ascent on c (eq. 4)
    dual_lr: float = 5.0  # dual step size on the ratio scale (lambda moves lr * (ratio - K) per round)
    dual_window: int = 256  # decisions in the query-ratio estimate
    dual_max: float = 1000.0  # projection interval [0, dual_max] for lambda
    qf: int | None = None  # fixed query frequency (no chunk-length head)
    dsrl: bool = False  # DSRL's reward (-1 per query) with fixed L = qf (default 20)
    l_min: int = 5
    l_max: int = 50
    noise: str = "tiled"  # "tiled" [32] | "full" [50 x 32]
    encoder: str = "cnn"  # "cnn" | "prefix"
    action_magnitude: float = 1.0
    steps: int = 100_000  # env steps of training
    eval_every: int = 10_000  # env steps between checkpoints (each one evaluated)
    eval_episodes: int = 10
    envs: int = 1
    eval_envs: int | None = None  # None: evaluate on the training envs; N: a separate set of N envs
    seed: int = 0
    out: str = "outputs/tarc"
    sac: SACConfig = field(default_factory=SACConfig)

    def __post_init__(self) -> None:
        if isinstance(self.sac, dict):
            self.sac = SACConfig(**self.sac)

    # -------------------------------------------------------------- derived
    @property
    def fixed_length(self) -> int | None:
        if self.dsrl:
            return self.qf if self.qf is not None else DSRL_QF
        return self.qf

    @property
    def reward_mode(self) -> str:
        return "query" if self.dsrl else "step"

    @property
    def initial_cost(self) -> float:
        if self.cost is not None:
            return float(self.cost)
        return 0.0 if self.dsrl else PAPER_COST

    @property
    def mode(self) -> str:
        if self.dsrl:
            return "dsrl"
        if self.qf is not None:
            return f"qf{self.qf}"
        return "budget" if self.budget is not None else "soft"

    def validate(self) -> None:
        """One-line ValueErrors for bad settings (the CLI turns them into usage errors)."""
        check_task(self.suite, self.task)
        check_cost(self.cost)
        check_budget(self.budget)
        check_lengths(self.l_min, self.l_max)
        check_qf(self.qf)
        if self.budget is not None and self.fixed_length is not None:
            raise ValueError("--budget needs the adaptive chunk length; it cannot be combined with --qf or --dsrl")
        for name in ("steps", "eval_every", "eval_episodes", "envs"):
            check_positive_int(name.replace("_", "-"), getattr(self, name))
        if self.eval_envs is not None:
            check_positive_int("eval-envs", self.eval_envs)
        if self.noise not in NOISE_SHAPES:
            raise ValueError(f"--noise {self.noise!r} is unknown; allowed: {', '.join(NOISE_SHAPES)}")
        if self.encoder not in ENCODERS:
            raise ValueError(f"--encoder {self.encoder!r} is unknown; allowed: {', '.join(ENCODERS)}")
        self.policy_config(device="cpu").validate()

    def policy_config(self, device: str | None = None, prefix_dim: int = 2048) -> TarcConfig:
        return TarcConfig(
            base=self.base,
            base_dtype=self.base_dtype,
            device=device,
            noise_shape=self.noise,
            action_magnitude=self.action_magnitude,
            l_min=self.l_min,
            l_max=self.l_max,
            fixed_length=self.fixed_length,
            encoder=self.encoder,
            prefix_dim=prefix_dim,
        )

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


def resolve_device(device: str) -> str:
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return device


def semi_markov_transition(rewards: np.ndarray, lengths, steps, terminated, truncated, success,
                           gamma: float, cost: float, reward_mode: str = "step") -> tuple[torch.Tensor, torch.Tensor]:
    """Per-decision reward R and executed steps k of one hold round (one decision per env).

    ``rewards`` is the env's ``[N, T]`` per-step reward; it is made time-major and handed to
    ``tarc_core.smdp.decision_rewards`` (eq. 3) with the episode ends as ``dones``, and the ``k`` it
    returns is checked against the env's own count. ``reward_mode="query"`` is DSRL's reward
    instead: -1 per query, 0 for the query during which the task succeeded, minus ``cost``.
    """
    r = torch.as_tensor(np.asarray(rewards), dtype=torch.float32).T.contiguous()  # [T, N]
    T, n = r.shape
    steps_t = torch.as_tensor(np.asarray(steps), dtype=torch.long)
    ends = torch.as_tensor(np.asarray(terminated) | np.asarray(truncated))
    dones = torch.zeros(T, n, dtype=torch.bool)
    has = steps_t > 0
    dones[(steps_t[has] - 1), torch.nonzero(has).flatten()] = ends[has]
    durations = torch.as_tensor(np.asarray(lengths), dtype=torch.long).clamp_min(1).view(1, n)
    R, k = decision_rewards(r, durations, gamma, cost, dones=dones)
    R, k = R[0], k[0]
    if not torch.equal(k, steps_t):
        raise RuntimeError(f"env executed {steps_t.tolist()} steps but the rewards imply {k.tolist()}")
    if reward_mode == "query":
        R = -(~torch.as_tensor(np.asarray(success))).float() - float(cost)
    return R, k


class Trainer:
    """Builds everything from a :class:`TrainConfig` and runs (or resumes) training."""

    def __init__(self, cfg: TrainConfig, resume: bool = False, env=None, eval_env=None, backbone=None):
        cfg.validate()
        self.out = Path(cfg.out).expanduser()
        self.resume_from = ckpt_io.latest_checkpoint(self.out) if resume else None
        if resume and self.resume_from is None:
            raise FileNotFoundError(f"--resume: no complete checkpoint under {self.out / 'checkpoints'}")
        if self.resume_from is not None:
            saved = json.loads((self.resume_from / "pretrained_model" / "train_config.json").read_text())
            steps = cfg.steps
            cfg = TrainConfig.from_dict(saved)
            cfg.steps = max(cfg.steps, steps)  # --steps may extend a resumed run
        self.cfg = cfg
        self.device = resolve_device(cfg.device)
        random.seed(cfg.seed)
        np.random.seed(cfg.seed)
        torch.manual_seed(cfg.seed)

        from .backbone import Pi0Backbone
        from .libero_env import LiberoVecEnv

        # "tiny" is always built with seed 0, so a saved policy that names base "tiny" finds the same pi0
        self.backbone = backbone or Pi0Backbone.load(cfg.base, device=self.device, dtype=cfg.base_dtype, seed=0)
        self.env = env or LiberoVecEnv(cfg.suite, cfg.task, num_envs=cfg.envs, seed=cfg.seed)
        self._eval_env = eval_env if eval_env is not None else (self.env if cfg.eval_envs is None else None)
        self._eval_env_args = (cfg.suite, cfg.task, cfg.eval_envs, cfg.seed + 1_000)

        self.policy_cfg = cfg.policy_config(device=self.device, prefix_dim=self.backbone.feature_dim)
        self.policy = TarcPolicy(self.policy_cfg).to(self.device)
        self.policy.attach_backbone(self.backbone)
        self.sac = SAC(self.policy.actor, self.policy.critic, self.policy_cfg.steering_action_dim, cfg.sac, seed=cfg.seed + 1)
        self.replay = ReplayBuffer(cfg.sac.replay_size, steering_obs_spec(self.policy_cfg),
                                   self.policy_cfg.steering_action_dim, seed=cfg.seed + 2)
        self.explore_gen = torch.Generator().manual_seed(cfg.seed + 3)
        self.augment_gen = torch.Generator().manual_seed(cfg.seed + 4)
        self.dual = (DualAscent(cfg.budget, cfg.dual_lr, init=cfg.initial_cost, max_value=cfg.dual_max)
                     if cfg.budget is not None else None)
        self.cost = cfg.initial_cost
        self.recent = collections.deque(maxlen=cfg.dual_window)  # (episode time t_n, k_n) of recent decisions
        self.env_steps = 0
        self.decisions = 0
        self.rounds = 0
        self.episodes = 0
        self.next_eval = cfg.eval_every
        self.history: list[dict] = []
        self.wall_time_s = 0.0  # training wall-clock, evaluations included, summed over sessions (saved per checkpoint)
        self.unevaluated: Path | None = None  # a restored checkpoint whose evaluation was cut
        if self.resume_from is not None:
            self._load(self.resume_from)
            print(f"resuming {self.out} from {self.resume_from.name} ({self.env_steps} env steps) with its saved "
                  f"settings, to {cfg.steps} env steps")

    # -------------------------------------------------------------- main loop
    def train(self) -> list[dict]:
        """Train until ``cfg.steps`` env steps; returns the evaluation of every checkpoint."""
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        cfg = self.cfg
        self._session = (time.time(), self.wall_time_s)
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "train_config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
        writer = SummaryWriter(str(self.out / "tensorboard"), purge_step=self.env_steps or None)
        bar = tqdm(total=cfg.steps, initial=min(self.env_steps, cfg.steps), unit="step", dynamic_ncols=True,
                   desc=f"tarc {cfg.mode} {cfg.suite}/{cfg.task}")
        n = self.env.num_envs
        try:
            if self.unevaluated is not None:  # evaluated on the envs before training resets them
                self.history.append(self._evaluate(self.unevaluated, writer))
                self.unevaluated = None
            obs = self.env.reset()
            ep = self._fresh_episodes(n)
            while self.env_steps < cfg.steps:
                obs, info = self._round(obs, ep, writer)
                bar.update(min(info["steps"], max(cfg.steps - bar.n, 0)))
                bar.set_postfix(L=f"{info['mean_L']:.1f}", c=f"{self.cost:.2f}", pi0_batch=info["pi0_batch"],
                                succ=f"{info['success_recent']:.2f}")
                if self.env_steps >= self.next_eval or self.env_steps >= cfg.steps:
                    while self.next_eval <= self.env_steps:  # advanced first: the checkpoint stores it
                        self.next_eval += cfg.eval_every
                    self.history.append(self._checkpoint_and_eval(writer))
                    if self.env_steps < cfg.steps:  # a checkpoint is a clean cut: resume == uninterrupted
                        obs = self.env.reset()
                        ep = self._fresh_episodes(n)
        finally:
            self.wall_time_s = self._elapsed()
            bar.close()
            writer.close()
        return self.history

    def _elapsed(self) -> float:
        start, before = self._session
        return before + time.time() - start

    def close(self) -> None:
        """Close the simulators while their renderer is alive (avoids EGL errors at interpreter exit)."""
        envs = {id(e): e for e in (self.env, self._eval_env) if e is not None}
        for env in envs.values():
            env.close()

    def _fresh_episodes(self, n: int) -> dict:
        return {"ret": np.zeros(n), "queries": np.zeros(n, dtype=np.int64), "t": np.zeros(n, dtype=np.int64),
                "lengths": [[] for _ in range(n)], "recent_success": collections.deque(maxlen=20)}

    def _round(self, obs: dict, ep: dict, writer) -> tuple[dict, dict]:
        """One decision for every env: one pi0 pass, the holds, the transitions, the SAC updates."""
        cfg, n = self.cfg, self.env.num_envs
        sobs = steering_observation(obs, self.policy_cfg, self.backbone if cfg.encoder == "prefix" else None)
        if self.replay.total_added < cfg.sac.warmup:
            decision = self.policy.random_decision(n, self.explore_gen)
        else:
            decision = self.policy.decide(sobs, deterministic=False, generator=self.explore_gen)
        calls0, samples0 = self.backbone.calls, self.backbone.samples
        chunk = self.backbone.sample_chunk(obs, decision.noise)
        pi0_batch = (self.backbone.samples - samples0) // max(self.backbone.calls - calls0, 1)
        res = self.env.run_chunks(chunk, decision.lengths.numpy(), np.ones(n, dtype=bool))
        # stored without the query cost: c is subtracted when a batch is drawn (one query per decision),
        # so after a dual-ascent step every transition in the replay is priced at the current lambda
        R, k = semi_markov_transition(res.rewards, decision.lengths.numpy(), res.steps, res.terminated,
                                      res.truncated, res.success, cfg.sac.gamma, 0.0, cfg.reward_mode)
        next_sobs = steering_observation(res.obs, self.policy_cfg, self.backbone if cfg.encoder == "prefix" else None)
        self.replay.add(sobs, decision.action, R, k, torch.as_tensor(res.terminated), next_sobs)

        steps = int(res.steps.sum())
        self.env_steps += steps
        self.decisions += n
        self.rounds += 1
        for i in range(n):
            self.recent.append((int(ep["t"][i]), int(res.steps[i])))
            ep["ret"][i] += float(res.rewards[i, : res.steps[i]].sum())
            ep["queries"][i] += 1
            ep["t"][i] += int(res.steps[i])
            ep["lengths"][i].append(int(decision.lengths[i]))

        if self.dual is not None:
            t_n, k_n = zip(*self.recent)
            ratio = decision_query_ratio(torch.tensor(t_n), torch.tensor(k_n), cfg.sac.gamma)
            self.cost = self.dual.update(ratio)
            writer.add_scalar("dual/query_ratio", float(ratio), self.env_steps)
            writer.add_scalar("dual/lambda", self.cost, self.env_steps)

        metrics: dict[str, list[float]] = collections.defaultdict(list)
        if self.replay.total_added >= cfg.sac.warmup:
            for _ in range(cfg.sac.utd * n):
                batch = self.replay.sample(cfg.sac.batch_size).to(self.device)
                batch.reward = batch.reward - self.cost  # eq. 3: R = sum_j gamma^j r_j - c
                aug = (lambda o: augment_images(o, self.augment_gen)) if cfg.encoder == "cnn" else None
                for key, v in self.sac.update(batch, augment=aug).items():
                    metrics[key].append(v)
        for key, v in metrics.items():
            writer.add_scalar(f"sac/{key}", float(np.mean(v)), self.env_steps)

        done = np.flatnonzero(res.terminated | res.truncated)
        for i in done:
            self.episodes += 1
            ep["recent_success"].append(float(res.success[i]))
            writer.add_scalar("train/success", float(res.success[i]), self.env_steps)
            writer.add_scalar("train/episode_return", ep["ret"][i], self.env_steps)
            writer.add_scalar("train/penalised_return", ep["ret"][i] - self.cost * ep["queries"][i], self.env_steps)
            writer.add_scalar("train/pi0_calls_per_episode", ep["queries"][i], self.env_steps)
            writer.add_scalar("train/episode_length", ep["t"][i], self.env_steps)
            writer.add_scalar("train/chunk_length_mean", float(np.mean(ep["lengths"][i])), self.env_steps)
            ep["ret"][i], ep["queries"][i], ep["t"][i], ep["lengths"][i] = 0.0, 0, 0, []
        writer.add_scalar("train/pi0_batch_size", pi0_batch, self.env_steps)
        writer.add_scalar("train/chunk_length", float(decision.lengths.float().mean()), self.env_steps)
        next_obs = self.env.reset(done.tolist()) if done.size else res.obs
        rs = ep["recent_success"]
        return next_obs, {"steps": steps, "mean_L": float(decision.lengths.float().mean()), "pi0_batch": int(pi0_batch),
                          "success_recent": float(np.mean(rs)) if rs else 0.0}

    # -------------------------------------------------------------- checkpoints
    @property
    def eval_env(self):
        if self._eval_env is None:
            from .libero_env import LiberoVecEnv

            suite, task, n_eval, seed = self._eval_env_args
            self._eval_env = LiberoVecEnv(suite, task, num_envs=n_eval, seed=seed)
        return self._eval_env

    def _checkpoint_and_eval(self, writer) -> dict:
        path = ckpt_io.checkpoint_dir(self.out, self.env_steps)
        self.wall_time_s = self._elapsed()
        self.save(path)
        return self._evaluate(path, writer)

    def _evaluate(self, path: Path, writer) -> dict:
        """Evaluate the policy as saved at checkpoint ``path``; its ``eval_info.json`` marks it evaluated."""
        env = self.eval_env
        resets = env.resets.copy()  # the training envs' init-state order must not depend on evaluations
        result = evaluate(self.policy, env, self.cfg.eval_episodes)
        env.resets[:] = resets
        result.update({"env_steps": self.env_steps, "decisions": self.decisions, "mode": self.cfg.mode,
                       "cost": self.cost, "checkpoint": str(path)})
        (path / "eval_info.json").write_text(json.dumps(result, indent=2))
        for key in ("success_rate", "pi0_calls_per_episode", "pi0_batch_size_mean"):
            writer.add_scalar(f"eval/{key}", result[key], self.env_steps)
        for key, v in result["chunk_length"].items():
            writer.add_scalar(f"eval/chunk_length_{key}", v, self.env_steps)
        writer.add_scalar("eval/episode_length_mean", result["episode_length"]["mean"], self.env_steps)
        writer.flush()
        tqdm_write(f"[{self.env_steps} env steps] success {result['success_rate']:.2f}  "
                   f"pi0 calls/episode {result['pi0_calls_per_episode']:.1f}  "
                   f"L {result['chunk_length']['mean']:.1f}+-{result['chunk_length']['std']:.1f}  -> {path}")
        return result

    def save(self, path: Path) -> None:
        """Write a complete checkpoint (see ``tarc_vla.checkpoint``), then mark it the latest."""
        ckpt_io.remove_incomplete(path)
        pm = path / "pretrained_model"
        self.policy.save_pretrained(pm)
        pre, post = make_tarc_pre_post_processors(self.policy_cfg)
        pre.save_pretrained(pm)
        post.save_pretrained(pm)
        (pm / "train_config.json").write_text(json.dumps(self.cfg.to_dict(), indent=2))
        ts = path / "training_state"
        ckpt_io.save_tree(self.sac.training_state(), ts, "sac")
        from safetensors.torch import save_file

        save_file(self.replay.state_dict(), str(ts / "replay.safetensors"))
        state = {
            "env_steps": self.env_steps, "decisions": self.decisions, "rounds": self.rounds,
            "episodes": self.episodes, "next_eval": self.next_eval, "cost": self.cost,
            "dual": self.dual.state_dict() if self.dual is not None else None,
            "recent": list(self.recent),
            "env_resets": self.env.resets.tolist(),
            "python_random": _jsonable(random.getstate()),
            "numpy_random": _jsonable(np.random.get_state()),
            "history": self.history,
            "time": time.time(),
            "wall_time_s": self.wall_time_s,
        }
        gens = {"explore": self.explore_gen.get_state(), "augment": self.augment_gen.get_state(),
                "torch": torch.get_rng_state()}
        ckpt_io.save_tree(gens, ts, "generators")
        (ts / "trainer_state.json").write_text(json.dumps(state, indent=2))  # written last: marks completeness
        ckpt_io.mark_latest(path)
        ckpt_io.prune_training_states(path)

    def _load(self, path: Path) -> None:
        from safetensors.torch import load_file, load_model

        pm, ts = path / "pretrained_model", path / "training_state"

        load_model(self.policy, str(pm / "model.safetensors"), device=str(self.device))
        self.sac.load_training_state(ckpt_io.load_tree(ts, "sac"))
        self.replay.load_state_dict(load_file(str(ts / "replay.safetensors")))
        state = json.loads((ts / "trainer_state.json").read_text())
        self.env_steps, self.decisions, self.rounds = state["env_steps"], state["decisions"], state["rounds"]
        self.episodes, self.next_eval, self.cost = state["episodes"], state["next_eval"], state["cost"]
        if self.dual is not None and state["dual"] is not None:
            self.dual.load_state_dict(state["dual"])
        self.recent.extend(tuple(x) for x in state["recent"])
        self.env.resets[:] = np.asarray(state["env_resets"], dtype=np.int64)
        random.setstate(_from_jsonable_random(state["python_random"]))
        np.random.set_state(_from_jsonable_numpy(state["numpy_random"]))
        self.wall_time_s = state.get("wall_time_s", 0.0)  # absent in checkpoints written before it was kept
        self.history = state["history"]  # evaluations before this checkpoint; add its own (written after saving)
        if (path / "eval_info.json").is_file():
            self.history.append(json.loads((path / "eval_info.json").read_text()))
        else:
            self.unevaluated = path
        gens = ckpt_io.load_tree(ts, "generators")
        self.explore_gen.set_state(gens["explore"])
        self.augment_gen.set_state(gens["augment"])
        torch.set_rng_state(gens["torch"])


def tqdm_write(msg: str) -> None:
    from tqdm import tqdm

    tqdm.write(msg)


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return {"__ndarray__": x.tolist(), "dtype": str(x.dtype)}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    return x


def _from_jsonable(x):
    if isinstance(x, dict) and "__ndarray__" in x:
        return np.asarray(x["__ndarray__"], dtype=x["dtype"])
    if isinstance(x, list):
        return [_from_jsonable(v) for v in x]
    return x


def _from_jsonable_random(x):
    version, internal, gauss = x
    return (version, tuple(internal), gauss)


def _from_jsonable_numpy(x):
    name, keys, pos, has_gauss, cached = _from_jsonable(x)
    return (name, keys, pos, has_gauss, cached)
