"""Baselines the recipe's policies are measured against.

``sb3``: stable-baselines3 PPO with an MLP on privileged simulator state (docs/design.md, "RL", the
"Gaussian-MLP PPO on the same env" row beside the RL stage). Importing this package is cheap:
stable-baselines3 and the simulators load when ``unified_vla.baselines.sb3`` is imported.
"""
