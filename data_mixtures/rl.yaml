# Stage IV (RL): one environment. PPO collects its own rollouts; this dataset supplies that
# env's demonstrations and, above all, the normalisation stats the actor was trained with.
name: rl
description: The single env RL fine-tunes on (single-arm tabletop pick-place).
datasets:
  - path: runs/data/tabletop_pickplace
    create: {env: uvla/TabletopPickPlace-v0}
    weight: 1.0
    loss: action
    stages: [rl]
