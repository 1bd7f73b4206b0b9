"""PPO on TARC's semi-Markov decision problem, split the way rsl_rl splits it.

    algorithm   ``PPOConfig`` and the pure loss ``compute_ppo_loss`` (semi-Markov GAE inside, as Brax)
    storage     ``RolloutStorage``: one training step's decisions, time-major, and its minibatches
    runner      ``PPORunner``: rollout -> update -> dual ascent on c -> logging -> checkpoint
    checkpoint  the checkpoint file (``save_checkpoint``, ``read_checkpoint``) and ``load_policy``
"""

from tarc_core.ppo.algorithm import PPOConfig, compute_ppo_loss
from tarc_core.ppo.checkpoint import CHECKPOINT_NAME, load_policy, read_checkpoint, save_checkpoint
from tarc_core.ppo.runner import PPORunner
from tarc_core.ppo.storage import RolloutStorage

__all__ = ["PPOConfig", "compute_ppo_loss", "RolloutStorage", "PPORunner", "CHECKPOINT_NAME",
           "save_checkpoint", "read_checkpoint", "load_policy"]
