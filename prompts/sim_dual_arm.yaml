# The simulated dual arms of uvla/BimanualHandover-v0 and uvla/BimanualLiftBar-v0
# (envs/mujoco/bimanual.xml): two Cartesian arms with parallel grippers, ALOHA-like layout,
# end-effector position deltas + gripper aperture per arm at 10 Hz.
name: sim_dual_arm
robot_tag: sim_dual_arm
kind: manipulation
arms: dual
waist: false
mobile_base: false
control_frequency_hz: 10
chunk_size: 16
cameras: [ego, cam_left_wrist, cam_right_wrist]
action_channels:
  - {name: left_dx, unit: m, family: eef_position_delta}
  - {name: left_dy, unit: m, family: eef_position_delta}
  - {name: left_dz, unit: m, family: eef_position_delta}
  - {name: left_gripper, unit: dimensionless, family: gripper}
  - {name: right_dx, unit: m, family: eef_position_delta}
  - {name: right_dy, unit: m, family: eef_position_delta}
  - {name: right_dz, unit: m, family: eef_position_delta}
  - {name: right_gripper, unit: dimensionless, family: gripper}
state_channels:
  - {name: left_x, unit: m, family: eef_position}
  - {name: left_y, unit: m, family: eef_position}
  - {name: left_z, unit: m, family: eef_position}
  - {name: left_gripper, unit: dimensionless, family: gripper}
  - {name: right_x, unit: m, family: eef_position}
  - {name: right_y, unit: m, family: eef_position}
  - {name: right_z, unit: m, family: eef_position}
  - {name: right_gripper, unit: dimensionless, family: gripper}
description: Two simulated Cartesian arms facing the same table (left at x < 0, right at x > 0 from the ego camera); each action moves each grasp point by (dx, dy, dz) and sets its aperture (0 closed, 1 open).
