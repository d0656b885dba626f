"""Simulation suite: gymnasium envs over MuJoCo, highway-env and SUMO, with scripted experts.

Importing this package registers the ids (``gym.make("uvla/TabletopPickPlace-v0")``) and
nothing heavier: each env module loads its simulator when it is first made.
"""

from unified_vla.envs.registration import SUITE, available_envs, register_all, suite_spec

register_all()

__all__ = ["SUITE", "available_envs", "register_all", "suite_spec"]
