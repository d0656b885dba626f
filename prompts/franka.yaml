# Franka-like single arm: 7 absolute joint positions + gripper at 15 Hz (DROID style).
name: franka
robot_tag: franka
kind: manipulation
arms: single
waist: false
mobile_base: false
control_frequency_hz: 15
chunk_size: 16
cameras: [third_person, cam_wrist]
action_channels:
  - {name: joint_1, unit: rad, family: joint_position}
  - {name: joint_2, unit: rad, family: joint_position}
  - {name: joint_3, unit: rad, family: joint_position}
  - {name: joint_4, unit: rad, family: joint_position}
  - {name: joint_5, unit: rad, family: joint_position}
  - {name: joint_6, unit: rad, family: joint_position}
  - {name: joint_7, unit: rad, family: joint_position}
  - {name: gripper, unit: dimensionless, family: gripper}
state_channels:
  - {name: joint_1, unit: rad, family: joint_position}
  - {name: joint_2, unit: rad, family: joint_position}
  - {name: joint_3, unit: rad, family: joint_position}
  - {name: joint_4, unit: rad, family: joint_position}
  - {name: joint_5, unit: rad, family: joint_position}
  - {name: joint_6, unit: rad, family: joint_position}
  - {name: joint_7, unit: rad, family: joint_position}
  - {name: gripper, unit: dimensionless, family: gripper}
description: Franka Panda-like 7-DoF arm; actions are absolute joint targets plus gripper aperture.
