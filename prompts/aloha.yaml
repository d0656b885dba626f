# ALOHA-like bimanual arms: 2 x (6 joints + gripper) = 14 channels at 50 Hz.
name: aloha
robot_tag: aloha
kind: manipulation
arms: dual
waist: false
mobile_base: false
control_frequency_hz: 50
chunk_size: 16
cameras: [ego, cam_left_wrist, cam_right_wrist]
action_channels:
  - {name: left_joint_1, unit: rad, family: joint_position}
  - {name: left_joint_2, unit: rad, family: joint_position}
  - {name: left_joint_3, unit: rad, family: joint_position}
  - {name: left_joint_4, unit: rad, family: joint_position}
  - {name: left_joint_5, unit: rad, family: joint_position}
  - {name: left_joint_6, unit: rad, family: joint_position}
  - {name: left_gripper, unit: dimensionless, family: gripper}
  - {name: right_joint_1, unit: rad, family: joint_position}
  - {name: right_joint_2, unit: rad, family: joint_position}
  - {name: right_joint_3, unit: rad, family: joint_position}
  - {name: right_joint_4, unit: rad, family: joint_position}
  - {name: right_joint_5, unit: rad, family: joint_position}
  - {name: right_joint_6, unit: rad, family: joint_position}
  - {name: right_gripper, unit: dimensionless, family: gripper}
state_channels:
  - {name: left_joint_1, unit: rad, family: joint_position}
  - {name: left_joint_2, unit: rad, family: joint_position}
  - {name: left_joint_3, unit: rad, family: joint_position}
  - {name: left_joint_4, unit: rad, family: joint_position}
  - {name: left_joint_5, unit: rad, family: joint_position}
  - {name: left_joint_6, unit: rad, family: joint_position}
  - {name: left_gripper, unit: dimensionless, family: gripper}
  - {name: right_joint_1, unit: rad, family: joint_position}
  - {name: right_joint_2, unit: rad, family: joint_position}
  - {name: right_joint_3, unit: rad, family: joint_position}
  - {name: right_joint_4, unit: rad, family: joint_position}
  - {name: right_joint_5, unit: rad, family: joint_position}
  - {name: right_joint_6, unit: rad, family: joint_position}
  - {name: right_gripper, unit: dimensionless, family: gripper}
description: ALOHA-like pair of 6-DoF arms with parallel grippers; absolute joint targets.
