# Stage III (SFT, teleop branch): one target embodiment's demonstrations only (here the
# single-arm tabletop pick-place, standing in for in-house teleoperation data).
name: sft-teleop
description: Single-embodiment SFT on the single-arm tabletop pick-place demonstrations.
datasets:
  - path: runs/data/tabletop_pickplace
    create: {env: uvla/TabletopPickPlace-v0}
    weight: 1.0
    loss: action
    stages: [sft]
