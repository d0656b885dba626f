# The simulated single arm of uvla/TabletopPickPlace-v0 (envs/mujoco/tabletop.xml): a Cartesian
# arm with a parallel gripper, end-effector position deltas + gripper aperture at 10 Hz.
name: sim_arm
robot_tag: sim_arm
kind: manipulation
arms: single
waist: false
mobile_base: false
control_frequency_hz: 10
chunk_size: 16
cameras: [third_person, cam_wrist]
action_channels:
  - {name: dx, unit: m, family: eef_position_delta}
  - {name: dy, unit: m, family: eef_position_delta}
  - {name: dz, unit: m, family: eef_position_delta}
  - {name: gripper, unit: dimensionless, family: gripper}
state_channels:
  - {name: x, unit: m, family: eef_position}
  - {name: y, unit: m, family: eef_position}
  - {name: z, unit: m, family: eef_position}
  - {name: gripper, unit: dimensionless, family: gripper}
description: Simulated Cartesian arm with a parallel gripper; each action moves the grasp point by (dx, dy, dz) and sets the aperture (0 closed, 1 open).
