# WidowX-like single arm (BridgeData style): end-effector deltas + gripper at 5 Hz.
name: widowx
robot_tag: widowx
kind: manipulation
arms: single
waist: false
mobile_base: false
control_frequency_hz: 5
chunk_size: 16
cameras: [third_person, cam_wrist]
action_channels:
  - {name: dx, unit: m, family: eef_position_delta}
  - {name: dy, unit: m, family: eef_position_delta}
  - {name: dz, unit: m, family: eef_position_delta}
  - {name: droll, unit: rad, family: eef_rotation_delta}
  - {name: dpitch, unit: rad, family: eef_rotation_delta}
  - {name: dyaw, unit: rad, family: eef_rotation_delta}
  - {name: gripper, unit: dimensionless, family: gripper}
state_channels:
  - {name: x, unit: m, family: eef_position}
  - {name: y, unit: m, family: eef_position}
  - {name: z, unit: m, family: eef_position}
  - {name: roll, unit: rad, family: eef_rotation_euler}
  - {name: pitch, unit: rad, family: eef_rotation_euler}
  - {name: yaw, unit: rad, family: eef_rotation_euler}
  - {name: gripper, unit: dimensionless, family: gripper}
description: WidowX 250-like 6-DoF arm with a parallel gripper; actions are EEF deltas per step.
