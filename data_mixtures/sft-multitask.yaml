# Stage III (SFT, multitask branch): the generalist. Balanced sampling: every dataset has the
# same explicit weight, whatever its size (manipulation, navigation and VL questions alike).
name: sft-multitask
description: Balanced multitask SFT over manipulation, navigation and VL data (equal weights).
datasets:
  - {path: runs/data/tabletop_single, weight: 1.0, loss: action, stages: [sft]}
  - {path: runs/data/tabletop_dual, weight: 1.0, loss: action, stages: [sft]}
  - {path: runs/data/nav_room, weight: 1.0, loss: action, stages: [sft]}
  - {path: runs/data/highway, weight: 1.0, loss: action, stages: [sft]}
  - {path: runs/data/sumo, weight: 1.0, loss: action, stages: [sft]}
  - {path: runs/data/vl_scenes, weight: 1.0, loss: vl, stages: [sft]}
