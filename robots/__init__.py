"""Robot platforms of TARC, one subpackage each (``rccar``; the contract is in ``robots.common.spec``).

Importing ``robots`` registers the gymnasium ids of every robot env (:mod:`robots.registration`), so
``gym.make("robots:TARC/RCCarPark-v0")`` works in a fresh interpreter (gymnasium >= 1.0 has no
plugin hook that would register them on ``import gymnasium``).
"""

from robots import registration as _registration  # noqa: F401
