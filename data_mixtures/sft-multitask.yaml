# Stage III (SFT, multitask branch): the generalist. Balanced sampling: every dataset has the
# same explicit weight, whatever its size (manipulation, navigation and VL questions alike).
name: sft-multitask
description: Balanced multitask SFT over manipulation, navigation and VL data (equal weights).
datasets:
  - {path: runs/data/tabletop_pickplace, weight: 1.0, loss: action, stages: [sft]}
  - {path: runs/data/bimanual_handover, weight: 1.0, loss: action, stages: [sft]}
  - {path: runs/data/bimanual_liftbar, weight: 1.0, loss: action, stages: [sft]}
  - {path: runs/data/mobile_nav, weight: 1.0, loss: action, stages: [sft]}
  - {path: runs/data/highway_parking, weight: 1.0, loss: action, stages: [sft]}
  - {path: runs/data/sumo_drive, weight: 1.0, loss: action, stages: [sft]}
  - {path: runs/data/vl_scenes, weight: 1.0, loss: vl, stages: [sft]}
