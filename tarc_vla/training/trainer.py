"""SAC on TARC's semi-Markov decision problem with a frozen pi0 on LIBERO.

Data flows one way: ``LiberoVecEnv`` (holds, render at decisions) -> steering observation ->
``TarcPolicy`` (noise + chunk length L) -> ``Pi0Backbone.sample_chunk`` (one pi0 pass for all envs
at their decision point) -> the hold -> the decision transition ``(s, a, G, k, terminated, s')``
in ``tarc_core.replay`` -> ``tarc_core.sac`` updates at the current query cost c -> checkpoints +
evaluation + TensorBoard.

Per-decision reward (eq. 3 = Proposition 1): the hold return ``G = sum_{j<k} gamma^j r_j``
(``tarc_core.smdp.decision_rewards``) with the env's ``r = -1`` per step until success (0 at the
success step, terminal; the step cap is a timeout, not terminal), stored unpenalised; the learner
subtracts c when it builds its TD target (``SAC.update(batch, cost=c)``, ``tarc_core.smdp.penalize``,
one query per decision), scales ``G - c`` to success units (``TrainConfig.reward_units``: failing
forever = -1, the critic starting there) and discounts the next decision by ``gamma^k``, gamma =
0.999 per env step. The noise dims and the chunk-length dim have separate temperatures and
entropy targets (:func:`entropy_groups`). Each checkpoint is evaluated twice: with sampled actions
(the primary ``success_rate``, DSRL's evaluation) and with the actor's mode (``deterministic_eval``).
So with a hard budget every stored transition is priced at the current lambda, not at the lambda
of the round that collected it. The modes (soft cost, budget, fixed QF, DSRL) are described in
``tarc_vla.training.config``; they only change L's source and c.

Several envs run at once: every round, all envs sit at a decision point, one pi0 pass serves them
all, and envs whose hold ends early (shorter L, success) wait for the others at no cost to their
dynamics (``LiberoVecEnv.run_chunks``); the achieved pi0 batch size is logged.

Checkpoints are written every ``eval_every`` env steps (and at the end), each one evaluated
(``tarc_vla.training.evaluation``) on the training envs (or on ``eval_envs`` separate ones), always
on the same init states. At a checkpoint the training envs are reset, so a resume continues from
exactly the state the uninterrupted run is in: networks, Adam states, temperature, target critic,
the replay buffer, lambda, every random generator and the envs' init-state counters are restored
(``tarc_vla.training.checkpoint``); only work after the newest checkpoint is redone. A checkpoint
whose evaluation was cut is evaluated first on resume, and the training wall-clock time
(``wall_time_s``, evaluations included) is summed over the sessions of a resumed run.
"""

from __future__ import annotations

import collections
import json
import random
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from tarc_core.lagrangian import DualAscent
from tarc_core.logger import TrainLogger
from tarc_core.replay import ReplayBuffer
from tarc_core.sac import SAC, EntropyGroup
from tarc_core.smdp import decision_query_ratio, decision_rewards, penalize
from tarc_vla.policy.configuration_tarc import with_image_size
from tarc_vla.policy.modeling_tarc import TarcPolicy, augment_images, steering_obs_spec, steering_observation
from tarc_vla.policy.processor_tarc import make_tarc_pre_post_processors
from tarc_core.settings import resume_config, to_dict
from tarc_vla.training import checkpoint as ckpt_io
from tarc_vla.training.config import TrainConfig
from tarc_vla.training.evaluation import evaluate
from tarc_vla.env.libero_env import IMAGE_SIZE

__all__ = ["Trainer", "semi_markov_transition", "entropy_groups"]


def semi_markov_transition(rewards: np.ndarray, lengths, steps, terminated, truncated, success,
                           gamma: float, reward_mode: str = "step") -> tuple[torch.Tensor, torch.Tensor]:
    """Unpenalised per-decision reward G and executed steps k of one hold round (one decision per env).

    ``rewards`` is the env's ``[N, T]`` per-step reward; it is made time-major and handed to
    ``tarc_core.smdp.decision_rewards`` (eq. 3 without the cost) with the episode ends as ``dones``,
    and the ``k`` it returns is checked against the env's own count. ``reward_mode="query"`` is
    DSRL's reward instead: -1 per query, 0 for the query during which the task succeeded. The query
    cost is the learner's to subtract.
    """
    r = torch.as_tensor(np.asarray(rewards), dtype=torch.float32).T.contiguous()  # [T, N]
    T, n = r.shape
    steps_t = torch.as_tensor(np.asarray(steps), dtype=torch.long)
    ends = torch.as_tensor(np.asarray(terminated) | np.asarray(truncated))
    dones = torch.zeros(T, n, dtype=torch.bool)
    has = steps_t > 0
    dones[(steps_t[has] - 1), torch.nonzero(has).flatten()] = ends[has]
    durations = torch.as_tensor(np.asarray(lengths), dtype=torch.long).clamp_min(1).view(1, n)
    R, k = decision_rewards(r, durations, gamma, dones=dones)
    R, k = R[0], k[0]
    if not torch.equal(k, steps_t):
        raise RuntimeError(f"env executed {steps_t.tolist()} steps but the rewards imply {k.tolist()}")
    if reward_mode == "query":
        R = -(~torch.as_tensor(np.asarray(success))).float()
    return R, k


def entropy_groups(cfg: TrainConfig) -> list[EntropyGroup]:
    """The noise dims (target -dims/2 unless set) and, with the adaptive head, the chunk-length dim with
    its own temperature and target."""
    pc, sc = cfg.policy, cfg.sac
    n = pc.noise_numel
    groups = [EntropyGroup("noise", 0, n, -n / 2.0 if sc.target_entropy is None else float(sc.target_entropy),
                           sc.init_temperature)]
    if pc.adaptive:
        groups.append(EntropyGroup("length", n, n + 1, sc.duration_target_entropy, sc.duration_init_temperature))
    return groups


class Trainer:
    """Builds everything from a :class:`TrainConfig` and runs (or resumes) training.

    ``resume=True`` continues ``cfg.out`` from its newest checkpoint with the run's own saved
    settings (``cfg.steps`` may extend it); ``env``, ``eval_env`` and ``backbone`` may be passed in
    already built (tests, studies).
    """

    def __init__(self, cfg: TrainConfig, resume: bool = False, env=None, eval_env=None, backbone=None,
                 progress: bool = True):
        self.progress = progress  # the tqdm bar (TensorBoard is written either way)
        self.out = Path(cfg.out).expanduser()
        self.resume_from = ckpt_io.resume_checkpoint(self.out) if resume else None
        if self.resume_from is not None:
            cfg = resume_config(TrainConfig, self.resume_from / "pretrained_model" / ckpt_io.TRAIN_CONFIG,
                                cfg.steps, out=cfg.out)
        self.cfg = cfg
        random.seed(cfg.seed)
        np.random.seed(cfg.seed)
        torch.manual_seed(cfg.seed)

        from tarc_vla.backbone.pi0 import Pi0Backbone
        from tarc_vla.env.libero_env import LiberoVecEnv

        self.policy_cfg = pc = cfg.policy
        self.device = pc.device
        # "tiny" is always built with seed 0, so a saved policy that names base "tiny" finds the same pi0
        self.backbone = backbone or Pi0Backbone.load(pc.base, device=self.device, dtype=pc.base_dtype, seed=0)
        self.render_size = cfg.render_size or self.backbone.render_size or IMAGE_SIZE
        self.env = env or LiberoVecEnv(cfg.suite, cfg.task, num_envs=cfg.envs, seed=cfg.seed, image_size=self.render_size)
        self._eval_env = eval_env if eval_env is not None else (self.env if cfg.eval_envs is None else None)
        self._eval_env_args = (cfg.suite, cfg.task, cfg.eval_envs, cfg.seed + 1_000)

        pc.prefix_dim = self.backbone.feature_dim
        pc.input_features = with_image_size(pc.input_features, getattr(self.env, "image_size", self.render_size))
        self.policy = TarcPolicy(pc).to(self.device)
        self.policy.attach_backbone(self.backbone)
        if cfg.critic_start != 0.0:  # success units: the untrained critic predicts the value of failing
            self.policy.critic.q.start_at(cfg.critic_start)
        self.sac = SAC(self.policy.actor, self.policy.critic, pc.steering_action_dim, cfg.sac, seed=cfg.seed + 1,
                       groups=entropy_groups(cfg), reward_scale=cfg.reward_scale)
        self.replay = ReplayBuffer(cfg.sac.replay_size, steering_obs_spec(pc), pc.steering_action_dim, seed=cfg.seed + 2)
        self.explore_gen = torch.Generator().manual_seed(cfg.seed + 3)
        self.augment_gen = torch.Generator().manual_seed(cfg.seed + 4)
        b = cfg.budget
        self.dual = DualAscent(b.k, b.dual_lr, init=b.cost, max_value=b.dual_max) if b.k is not None else None
        self.cost = b.cost  # the current query cost c: fixed, or lambda
        self.recent = collections.deque(maxlen=b.dual_window)  # (episode time t_n, k_n) of recent decisions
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
    def train(self, on_checkpoint: Callable[[list[dict]], None] | None = None) -> list[dict]:
        """Train until ``cfg.steps`` env steps; returns the evaluation of every checkpoint.
        ``on_checkpoint(history)`` is called after each evaluated checkpoint (e.g. to record a run's
        progress where a later session can read it even if this one is cut short)."""
        cfg = self.cfg
        self._session = (time.time(), self.wall_time_s)
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / ckpt_io.TRAIN_CONFIG).write_text(json.dumps(to_dict(cfg), indent=2))
        n = self.env.num_envs
        log = TrainLogger(self.out / "tensorboard", total=cfg.steps, initial=self.env_steps,
                          desc=f"tarc {cfg.mode} {cfg.suite}/{cfg.task}", progress=self.progress)
        try:
            if self.unevaluated is not None:  # evaluated on the envs before training resets them
                self.history.append(self._evaluate(self.unevaluated, log))
                self.unevaluated = None
                if on_checkpoint is not None:
                    on_checkpoint(self.history)
            obs = self.env.reset()
            ep = self._fresh_episodes(n)
            while self.env_steps < cfg.steps:
                obs, info = self._round(obs, ep, log)
                log.advance(self.env_steps, L=f"{info['mean_L']:.1f}", c=f"{self.cost:.2f}", pi0_batch=info["pi0_batch"],
                            succ=f"{info['success_recent']:.2f}")
                if self.env_steps >= self.next_eval or self.env_steps >= cfg.steps:
                    while self.next_eval <= self.env_steps:  # advanced first: the checkpoint stores it
                        self.next_eval += cfg.eval_every
                    self.history.append(self._checkpoint_and_eval(log))
                    if on_checkpoint is not None:
                        on_checkpoint(self.history)
                    if self.env_steps < cfg.steps:  # a checkpoint is a clean cut: resume == uninterrupted
                        obs = self.env.reset()
                        ep = self._fresh_episodes(n)
        finally:
            self.wall_time_s = self._elapsed()
            log.close()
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

    def _round(self, obs: dict, ep: dict, log: TrainLogger) -> tuple[dict, dict]:
        """One decision for every env: one pi0 pass, the holds, the transitions, the SAC updates."""
        cfg, n = self.cfg, self.env.num_envs
        prefix = self.backbone if self.policy_cfg.encoder == "prefix" else None
        cached = getattr(self, "_next_sobs", None)
        sobs = cached if cached is not None and cached[0] is obs else None
        sobs = sobs[1] if sobs is not None else steering_observation(obs, self.policy_cfg, prefix)
        if self.replay.total_added < cfg.sac.warmup:
            decision = self.policy.random_decision(n, self.explore_gen)
        else:
            decision = self.policy.decide(sobs, deterministic=False, generator=self.explore_gen)
        calls0, samples0 = self.backbone.calls, self.backbone.samples
        chunk = self.backbone.sample_chunk(obs, decision.noise)
        pi0_batch = (self.backbone.samples - samples0) // max(self.backbone.calls - calls0, 1)
        res = self.env.run_chunks(chunk, decision.lengths.numpy(), np.ones(n, dtype=bool))
        G, k = semi_markov_transition(res.rewards, decision.lengths.numpy(), res.steps, res.terminated,
                                      res.truncated, res.success, cfg.sac.gamma, cfg.reward_mode)
        next_sobs = steering_observation(res.obs, self.policy_cfg, prefix)
        self.replay.add(sobs, decision.action, G, k, torch.as_tensor(res.terminated), next_sobs)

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
            log.scalars({"query_ratio": float(ratio), "lambda": self.cost}, self.env_steps, prefix="dual")

        metrics: dict[str, list[torch.Tensor]] = collections.defaultdict(list)
        if self.replay.total_added >= cfg.sac.warmup:
            aug = (lambda o: augment_images(o, self.augment_gen)) if self.policy_cfg.encoder == "cnn" else None
            # the round's minibatches in one draw and one copy (the replay does not change within the round)
            for batch in self.replay.sample_batches(cfg.sac.utd * n, cfg.sac.batch_size, self.device):
                for key, v in self.sac.update(batch, augment=aug, cost=self.cost).items():
                    metrics[key].append(v)
        log.scalars({key: float(torch.stack(v).double().mean()) for key, v in metrics.items()}, self.env_steps, prefix="sac")

        done = np.flatnonzero(res.terminated | res.truncated)
        for i in done:
            self.episodes += 1
            ep["recent_success"].append(float(res.success[i]))
            log.scalars({"success": float(res.success[i]), "episode_return": ep["ret"][i],
                         "penalised_return": penalize(ep["ret"][i], ep["queries"][i], self.cost),
                         "pi0_calls_per_episode": ep["queries"][i], "episode_length": ep["t"][i],
                         "chunk_length_mean": float(np.mean(ep["lengths"][i]))}, self.env_steps, prefix="train")
            ep["ret"][i], ep["queries"][i], ep["t"][i], ep["lengths"][i] = 0.0, 0, 0, []
        log.scalars({"pi0_batch_size": pi0_batch, "chunk_length": float(decision.lengths.float().mean())},
                    self.env_steps, prefix="train")
        next_obs = self.env.reset(done.tolist()) if done.size else res.obs
        # the next round's steering observation is this one's next_sobs unless an env was reset
        self._next_sobs = None if done.size else (next_obs, next_sobs)
        rs = ep["recent_success"]
        return next_obs, {"steps": steps, "mean_L": float(decision.lengths.float().mean()), "pi0_batch": int(pi0_batch),
                          "success_recent": float(np.mean(rs)) if rs else 0.0}

    # -------------------------------------------------------------- checkpoints
    @property
    def eval_env(self):
        if self._eval_env is None:
            from tarc_vla.env.libero_env import LiberoVecEnv

            suite, task, n_eval, seed = self._eval_env_args
            self._eval_env = LiberoVecEnv(suite, task, num_envs=n_eval, seed=seed)
        return self._eval_env

    def _checkpoint_and_eval(self, log: TrainLogger) -> dict:
        path = ckpt_io.checkpoint_dir(self.out, self.cfg.steps, self.env_steps)
        self.wall_time_s = self._elapsed()
        self.save(path)
        return self._evaluate(path, log)

    def _evaluate(self, path: Path, log: TrainLogger) -> dict:
        """Evaluate the policy as saved at checkpoint ``path``; its ``eval_info.json`` marks it evaluated."""
        env = self.eval_env
        resets = env.resets.copy()  # the training envs' init-state order must not depend on evaluations
        # sampled actions (DSRL's evaluation, what training runs; the same seed at every checkpoint), then the mode
        result = evaluate(self.policy, env, self.cfg.eval_episodes, deterministic=False, seed=self.cfg.seed + 7)
        det = evaluate(self.policy, env, self.cfg.eval_episodes, deterministic=True)
        env.resets[:] = resets
        result.update({"env_steps": self.env_steps, "decisions": self.decisions, "mode": self.cfg.mode,
                       "cost": self.cost, "checkpoint": str(path), "deterministic_eval": det})
        (path / "eval_info.json").write_text(json.dumps(result, indent=2))
        log.scalars({"success_rate_deterministic": det["success_rate"],
                     "pi0_calls_per_episode_deterministic": det["pi0_calls_per_episode"]}, self.env_steps, prefix="eval")
        log.scalars({key: result[key] for key in ("success_rate", "pi0_calls_per_episode", "pi0_batch_size_mean")}
                    | {f"chunk_length_{key}": v for key, v in result["chunk_length"].items()}
                    | {"episode_length_mean": result["episode_length"]["mean"]}, self.env_steps, prefix="eval")
        log.write(f"[{self.env_steps} env steps] success sampled {result['success_rate']:.2f} / mode "
                  f"{det['success_rate']:.2f}  "
                  f"pi0 calls/episode {result['pi0_calls_per_episode']:.1f}  "
                  f"L {result['chunk_length']['mean']:.1f}+-{result['chunk_length']['std']:.1f}  -> {path}")
        return result

    def _generators(self) -> dict[str, torch.Generator]:
        return {"explore": self.explore_gen, "augment": self.augment_gen}

    def save(self, path: Path) -> None:
        """Write a complete checkpoint (``tarc_vla.training.checkpoint``) and mark it the latest."""
        state = {
            "env_steps": self.env_steps, "decisions": self.decisions, "rounds": self.rounds,
            "episodes": self.episodes, "next_eval": self.next_eval, "cost": self.cost,
            "dual": self.dual.state_dict() if self.dual is not None else None,
            "recent": list(self.recent),
            "env_resets": self.env.resets.tolist(),
            "history": self.history,
            "time": time.time(),
            "wall_time_s": self.wall_time_s,
        }
        ckpt_io.save_checkpoint(path, env_steps=self.env_steps, policy=self.policy,
                                processors=make_tarc_pre_post_processors(self.policy_cfg),
                                train_config=to_dict(self.cfg), sac=self.sac, replay=self.replay,
                                generators=self._generators(), state=state)

    def _load(self, path: Path) -> None:
        state = ckpt_io.load_checkpoint(path, policy=self.policy, sac=self.sac, replay=self.replay,
                                        generators=self._generators())
        self.env_steps, self.decisions, self.rounds = state["env_steps"], state["decisions"], state["rounds"]
        self.episodes, self.next_eval, self.cost = state["episodes"], state["next_eval"], state["cost"]
        if self.dual is not None and state["dual"] is not None:
            self.dual.load_state_dict(state["dual"])
        self.recent.extend(tuple(x) for x in state["recent"])
        self.env.resets[:] = np.asarray(state["env_resets"], dtype=np.int64)
        self.wall_time_s = state["wall_time_s"]
        self.history = state["history"]  # evaluations before this checkpoint; add its own (written after saving)
        if (path / "eval_info.json").is_file():
            self.history.append(json.loads((path / "eval_info.json").read_text()))
        else:
            self.unevaluated = path
