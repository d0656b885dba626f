# Humanoid upper body: 2 x (7 arm joints + 6 hand joints) + 2 waist joints = 28 channels, mobile base.
name: humanoid_upper
robot_tag: humanoid
kind: manipulation
arms: dual
waist: true
mobile_base: true
control_frequency_hz: 30
chunk_size: 16
cameras: [ego, cam_left_wrist, cam_right_wrist]
action_channels:
  - {name: left_joint_1, unit: rad, family: joint_position}
  - {name: left_joint_2, unit: rad, family: joint_position}
  - {name: left_joint_3, unit: rad, family: joint_position}
  - {name: left_joint_4, unit: rad, family: joint_position}
  - {name: left_joint_5, unit: rad, family: joint_position}
  - {name: left_joint_6, unit: rad, family: joint_position}
  - {name: left_joint_7, unit: rad, family: joint_position}
  - {name: left_hand_1, unit: rad, family: dexterous_hand}
  - {name: left_hand_2, unit: rad, family: dexterous_hand}
  - {name: left_hand_3, unit: rad, family: dexterous_hand}
  - {name: left_hand_4, unit: rad, family: dexterous_hand}
  - {name: left_hand_5, unit: rad, family: dexterous_hand}
  - {name: left_hand_6, unit: rad, family: dexterous_hand}
  - {name: right_joint_1, unit: rad, family: joint_position}
  - {name: right_joint_2, unit: rad, family: joint_position}
  - {name: right_joint_3, unit: rad, family: joint_position}
  - {name: right_joint_4, unit: rad, family: joint_position}
  - {name: right_joint_5, unit: rad, family: joint_position}
  - {name: right_joint_6, unit: rad, family: joint_position}
  - {name: right_joint_7, unit: rad, family: joint_position}
  - {name: right_hand_1, unit: rad, family: dexterous_hand}
  - {name: right_hand_2, unit: rad, family: dexterous_hand}
  - {name: right_hand_3, unit: rad, family: dexterous_hand}
  - {name: right_hand_4, unit: rad, family: dexterous_hand}
  - {name: right_hand_5, unit: rad, family: dexterous_hand}
  - {name: right_hand_6, unit: rad, family: dexterous_hand}
  - {name: waist_yaw, unit: rad, family: waist}
  - {name: waist_pitch, unit: rad, family: waist}
state_channels:
  - {name: left_joint_1, unit: rad, family: joint_position}
  - {name: left_joint_2, unit: rad, family: joint_position}
  - {name: left_joint_3, unit: rad, family: joint_position}
  - {name: left_joint_4, unit: rad, family: joint_position}
  - {name: left_joint_5, unit: rad, family: joint_position}
  - {name: left_joint_6, unit: rad, family: joint_position}
  - {name: left_joint_7, unit: rad, family: joint_position}
  - {name: left_hand_1, unit: rad, family: dexterous_hand}
  - {name: left_hand_2, unit: rad, family: dexterous_hand}
  - {name: left_hand_3, unit: rad, family: dexterous_hand}
  - {name: left_hand_4, unit: rad, family: dexterous_hand}
  - {name: left_hand_5, unit: rad, family: dexterous_hand}
  - {name: left_hand_6, unit: rad, family: dexterous_hand}
  - {name: right_joint_1, unit: rad, family: joint_position}
  - {name: right_joint_2, unit: rad, family: joint_position}
  - {name: right_joint_3, unit: rad, family: joint_position}
  - {name: right_joint_4, unit: rad, family: joint_position}
  - {name: right_joint_5, unit: rad, family: joint_position}
  - {name: right_joint_6, unit: rad, family: joint_position}
  - {name: right_joint_7, unit: rad, family: joint_position}
  - {name: right_hand_1, unit: rad, family: dexterous_hand}
  - {name: right_hand_2, unit: rad, family: dexterous_hand}
  - {name: right_hand_3, unit: rad, family: dexterous_hand}
  - {name: right_hand_4, unit: rad, family: dexterous_hand}
  - {name: right_hand_5, unit: rad, family: dexterous_hand}
  - {name: right_hand_6, unit: rad, family: dexterous_hand}
  - {name: waist_yaw, unit: rad, family: waist}
  - {name: waist_pitch, unit: rad, family: waist}
description: Humanoid upper body (GR-1 / G1 style) with dexterous hands, a 2-DoF waist and a wheeled base.
