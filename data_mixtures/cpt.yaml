# Stage II (CPT): the heterogeneous mixture, manipulation-heavy (74% as in the Qwen-VLA report),
# plus navigation, synthetic egocentric human hands and vision-language data. Group shares are
# exact; inside a group, datasets split the share by n^alpha (n = frames).
# Create the missing datasets with `uvla data prepare cpt` (each entry's `create` says how).
name: cpt
description: Manipulation-heavy mixture (74%), plus navigation, human hands and VL data.
alpha: 0.43
groups:
  manipulation: 0.74
  navigation: 0.12
  human: 0.04
  vision_language: 0.1
datasets:
  - path: runs/data/tabletop_pickplace
    create: {env: uvla/TabletopPickPlace-v0}
    group: manipulation
    weight: n^alpha
    loss: action
    stages: [cpt]
    instructions: ['{task}', 'please {task}', '{task} carefully']
  - path: runs/data/bimanual_handover
    create: {env: uvla/BimanualHandover-v0}
    group: manipulation
    weight: n^alpha
    loss: action
    stages: [cpt]
  - path: runs/data/bimanual_liftbar
    create: {env: uvla/BimanualLiftBar-v0}
    group: manipulation
    weight: n^alpha
    loss: action
    stages: [cpt]
  - path: runs/data/mobile_nav
    create: {env: uvla/MobileNav-v0}
    group: navigation
    weight: n^alpha
    loss: action
    stages: [cpt]
  - path: runs/data/highway_parking
    create: {env: uvla/HighwayParking-v0}
    group: navigation
    weight: n^alpha
    loss: action
    stages: [cpt]
  - path: runs/data/sumo_drive
    create: {env: uvla/SumoDrive-v0}
    group: navigation
    weight: n^alpha
    loss: action
    stages: [cpt]
  - path: runs/data/human_hands
    create: {generator: human_hands}
    embodiment: human_hands
    group: human
    weight: n^alpha
    loss: action
    stages: [cpt]
  - path: runs/data/vl_scenes
    create: {generator: vl}
    group: vision_language
    weight: 1.0
    loss: vl
    stages: [cpt]
