# Stage II (CPT): the heterogeneous mixture, manipulation-heavy (74% as in the Qwen-VLA report),
# plus navigation, synthetic egocentric human hands and vision-language data. Group shares are
# exact; inside a group, datasets split the share by n^alpha (n = frames).
# Create the data: `uvla collect --env uvla/<Env>-v0 --out runs/data/<env>` (TabletopPickPlace ->
# tabletop_pickplace, ...), `uvla data hands --out runs/data/human_hands` and
# `uvla data vl --out runs/data/vl_scenes`.
name: cpt
description: Manipulation-heavy mixture (74%), plus navigation, human hands and VL data.
alpha: 0.43
groups:
  manipulation: 0.74
  navigation: 0.12
  human: 0.04
  vision_language: 0.10
datasets:
  - {path: runs/data/tabletop_pickplace, weight: n^alpha, loss: action, group: manipulation, stages: [cpt],
     instructions: ["{task}", "please {task}", "{task} carefully"]}
  - {path: runs/data/bimanual_handover, weight: n^alpha, loss: action, group: manipulation, stages: [cpt]}
  - {path: runs/data/bimanual_liftbar, weight: n^alpha, loss: action, group: manipulation, stages: [cpt]}
  - {path: runs/data/mobile_nav, weight: n^alpha, loss: action, group: navigation, stages: [cpt]}
  - {path: runs/data/highway_parking, weight: n^alpha, loss: action, group: navigation, stages: [cpt]}
  - {path: runs/data/sumo_drive, weight: n^alpha, loss: action, group: navigation, stages: [cpt]}
  - {path: runs/data/human_hands, embodiment: human_hands, weight: n^alpha, loss: action, group: human, stages: [cpt]}
  - {path: runs/data/vl_scenes, weight: 1.0, loss: vl, group: vision_language, stages: [cpt]}
