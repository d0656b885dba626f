# Stage III (SFT, multitask branch): the generalist. Balanced sampling: every dataset has the
# same explicit weight, whatever its size (manipulation, navigation and VL questions alike).
name: sft-multitask
description: Balanced multitask SFT over manipulation, navigation and VL data (equal weights).
datasets:
  - path: runs/data/tabletop_pickplace
    create: {env: uvla/TabletopPickPlace-v0}
    weight: 1.0
    loss: action
    stages: [sft]
  - path: runs/data/bimanual_handover
    create: {env: uvla/BimanualHandover-v0}
    weight: 1.0
    loss: action
    stages: [sft]
  - path: runs/data/bimanual_liftbar
    create: {env: uvla/BimanualLiftBar-v0}
    weight: 1.0
    loss: action
    stages: [sft]
  - path: runs/data/mobile_nav
    create: {env: uvla/MobileNav-v0}
    weight: 1.0
    loss: action
    stages: [sft]
  - path: runs/data/highway_parking
    create: {env: uvla/HighwayParking-v0}
    weight: 1.0
    loss: action
    stages: [sft]
  - path: runs/data/sumo_drive
    create: {env: uvla/SumoDrive-v0}
    weight: 1.0
    loss: action
    stages: [sft]
  - path: runs/data/vl_scenes
    create: {generator: vl}
    weight: 1.0
    loss: vl
    stages: [sft]
