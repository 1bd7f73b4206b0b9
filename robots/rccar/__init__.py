"""The ETH 1:10 RC car doing the reverse-parking drift (paper section 4, appendix B), in torch.

Modules, in the order data flows (the robot contract of ``robots.common``):
    sim     blended kinematic / Pacejka model, the authors' RK integrator (``step``, ``DEFAULT_PARAMS``)
    task    reward, tolerance, start distributions, domain-randomisation ranges
    env     ``RCCarVecEnv`` (batched ``tarc_core`` VecEnv) and ``RCCarGymEnv`` (gymnasium, id TARC/RCCarPark-v0)
    config  ``RCCarTrainConfig`` (the ``tarc rccar train`` flags), its PPO preset and ``make_env``
    eval    fixed evaluation episodes, metrics and the episode plot (``tarc rccar eval``)

``SPEC`` is what ``tarc`` discovers; ``robots.common.run.train(SPEC, RCCarTrainConfig(...), out)``
trains a run from Python.
"""

from robots import registration as _registration  # noqa: F401  (registers TARC/RCCarPark-v0)
from robots.common.spec import Command, RobotSpec
from robots.rccar.config import RCCarTrainConfig, make_env, make_ppo_config
from robots.rccar.eval import RCCarEvalOptions, run_eval

__all__ = ["SPEC"]

SPEC = RobotSpec(
    help="RC-car drift parking (paper section 4, appendix B)",
    train_config=RCCarTrainConfig,
    make_env=make_env,
    ppo_config=make_ppo_config,
    eval=Command("eval", "evaluate a checkpoint on the fixed evaluation episodes", RCCarEvalOptions, run_eval),
)
