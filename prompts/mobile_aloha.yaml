# Mobile-ALOHA-like: two arms (14) + mobile base velocity (2) = 16 channels at 50 Hz.
name: mobile_aloha
robot_tag: mobile_aloha
kind: manipulation
arms: dual
waist: false
mobile_base: true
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
  - {name: base_linear_velocity, unit: m/s, family: base_velocity}
  - {name: base_angular_velocity, unit: rad/s, family: base_velocity}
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
description: Mobile ALOHA-like dual arms on a differential-drive base.
