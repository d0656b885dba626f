# Stage III (SFT, teleop branch): one target embodiment's demonstrations only (here the
# single-arm tabletop, standing in for in-house teleoperation data).
name: sft-teleop
description: Single-embodiment SFT on the single-arm tabletop demonstrations.
datasets:
  - {path: runs/data/tabletop_single, weight: 1.0, loss: action, stages: [sft]}
