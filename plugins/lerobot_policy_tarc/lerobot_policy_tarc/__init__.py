"""lerobot plugin for the TARC policy (type ``"tarc"``).

lerobot's scripts (``lerobot-eval``, ``lerobot-train``, ``lerobot-record`` ...) call
``register_third_party_plugins()``, which imports this package because its distribution name
starts with ``lerobot_policy_``. Importing ``tarc_vla.policy.configuration_tarc`` registers
``TarcConfig`` under ``"tarc"``; lerobot's factory then finds ``tarc_vla.policy.modeling_tarc.TarcPolicy``
and ``tarc_vla.policy.processor_tarc.make_tarc_pre_post_processors`` by its naming convention.
"""

from tarc_vla.policy.configuration_tarc import TarcConfig

__all__ = ["TarcConfig"]
