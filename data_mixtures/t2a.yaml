# Stage I (T2A): every action dataset, prompt text only (the stage loads no image).
# Datasets are created by the recipe: `uvla collect --env uvla/<Env>-v0 --out runs/data/<env>` for the
# simulation envs, `uvla data hands --out runs/data/human_hands` for the synthetic hands.
# Weights: pi0's n^alpha rule (n = frames, alpha below), so big datasets do not drown small ones.
name: t2a
description: All action data, text only; n^alpha weights.
alpha: 0.43
datasets:
  - {path: runs/data/tabletop_pickplace, weight: n^alpha, loss: action, stages: [t2a]}
  - {path: runs/data/bimanual_handover, weight: n^alpha, loss: action, stages: [t2a]}
  - {path: runs/data/bimanual_liftbar, weight: n^alpha, loss: action, stages: [t2a]}
  - {path: runs/data/mobile_nav, weight: n^alpha, loss: action, stages: [t2a]}
  - {path: runs/data/highway_parking, weight: n^alpha, loss: action, stages: [t2a]}
  - {path: runs/data/sumo_drive, weight: n^alpha, loss: action, stages: [t2a]}
  - {path: runs/data/human_hands, embodiment: human_hands, weight: n^alpha, loss: action, stages: [t2a]}
