# Stage I (T2A): every action dataset, prompt text only (the stage loads no image).
# Create the missing datasets with `uvla data prepare t2a` (each entry's `create` says how).
# Weights: pi0's n^alpha rule (n = frames, alpha below), so big datasets do not drown small ones.
name: t2a
description: All action data, text only; n^alpha weights.
alpha: 0.43
datasets:
  - path: runs/data/tabletop_pickplace
    create: {env: uvla/TabletopPickPlace-v0}
    weight: n^alpha
    loss: action
    stages: [t2a]
  - path: runs/data/bimanual_handover
    create: {env: uvla/BimanualHandover-v0}
    weight: n^alpha
    loss: action
    stages: [t2a]
  - path: runs/data/bimanual_liftbar
    create: {env: uvla/BimanualLiftBar-v0}
    weight: n^alpha
    loss: action
    stages: [t2a]
  - path: runs/data/mobile_nav
    create: {env: uvla/MobileNav-v0}
    weight: n^alpha
    loss: action
    stages: [t2a]
  - path: runs/data/highway_parking
    create: {env: uvla/HighwayParking-v0}
    weight: n^alpha
    loss: action
    stages: [t2a]
  - path: runs/data/sumo_drive
    create: {env: uvla/SumoDrive-v0}
    weight: n^alpha
    loss: action
    stages: [t2a]
  - path: runs/data/human_hands
    create: {generator: human_hands}
    embodiment: human_hands
    weight: n^alpha
    loss: action
    stages: [t2a]
