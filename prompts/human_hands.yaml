# Two human hands from egocentric video: per hand 6 wrist SE(3) dims (translation + axis-angle
# relative to the chunk's first frame) + 10 PCA eigengrasp coefficients of the 45-dim finger pose = 32.
name: human_hands
robot_tag: human
kind: human
arms: dual
waist: false
mobile_base: false
control_frequency_hz: 10
chunk_size: 16
cameras: [ego]
action_channels:
  - {name: left_wrist_tx, unit: m, family: wrist_se3}
  - {name: left_wrist_ty, unit: m, family: wrist_se3}
  - {name: left_wrist_tz, unit: m, family: wrist_se3}
  - {name: left_wrist_rx, unit: rad, family: wrist_se3}
  - {name: left_wrist_ry, unit: rad, family: wrist_se3}
  - {name: left_wrist_rz, unit: rad, family: wrist_se3}
  - {name: left_eigengrasp_1, unit: dimensionless, family: eigengrasp}
  - {name: left_eigengrasp_2, unit: dimensionless, family: eigengrasp}
  - {name: left_eigengrasp_3, unit: dimensionless, family: eigengrasp}
  - {name: left_eigengrasp_4, unit: dimensionless, family: eigengrasp}
  - {name: left_eigengrasp_5, unit: dimensionless, family: eigengrasp}
  - {name: left_eigengrasp_6, unit: dimensionless, family: eigengrasp}
  - {name: left_eigengrasp_7, unit: dimensionless, family: eigengrasp}
  - {name: left_eigengrasp_8, unit: dimensionless, family: eigengrasp}
  - {name: left_eigengrasp_9, unit: dimensionless, family: eigengrasp}
  - {name: left_eigengrasp_10, unit: dimensionless, family: eigengrasp}
  - {name: right_wrist_tx, unit: m, family: wrist_se3}
  - {name: right_wrist_ty, unit: m, family: wrist_se3}
  - {name: right_wrist_tz, unit: m, family: wrist_se3}
  - {name: right_wrist_rx, unit: rad, family: wrist_se3}
  - {name: right_wrist_ry, unit: rad, family: wrist_se3}
  - {name: right_wrist_rz, unit: rad, family: wrist_se3}
  - {name: right_eigengrasp_1, unit: dimensionless, family: eigengrasp}
  - {name: right_eigengrasp_2, unit: dimensionless, family: eigengrasp}
  - {name: right_eigengrasp_3, unit: dimensionless, family: eigengrasp}
  - {name: right_eigengrasp_4, unit: dimensionless, family: eigengrasp}
  - {name: right_eigengrasp_5, unit: dimensionless, family: eigengrasp}
  - {name: right_eigengrasp_6, unit: dimensionless, family: eigengrasp}
  - {name: right_eigengrasp_7, unit: dimensionless, family: eigengrasp}
  - {name: right_eigengrasp_8, unit: dimensionless, family: eigengrasp}
  - {name: right_eigengrasp_9, unit: dimensionless, family: eigengrasp}
  - {name: right_eigengrasp_10, unit: dimensionless, family: eigengrasp}
description: Egocentric human demonstrations folded in as one more embodiment (MANO-style hands).
