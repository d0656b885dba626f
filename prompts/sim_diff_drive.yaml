# The held-out robot of `uvla transfer` (uvla/MobileNavDiffDrive-v0, unified_vla/envs/mobile_nav_diff_drive.py): a
# differential-drive base in the MobileNav room. It cannot move sideways: one (forward, turn) arc per step at 2 Hz,
# where sim_base, the pretraining robot of the same room, takes holonomic (dx, dy, dtheta) waypoints at 4 Hz.
# Its data must never enter T2A or CPT (no data_mixtures/ file lists it; tests/test_transfer.py checks).
name: sim_diff_drive
robot_tag: sim_diff_drive
kind: navigation
arms: none
waist: false
mobile_base: true
control_frequency_hz: 2
chunk_size: 8
cameras: [ego]
navigation:
  waypoint_convention: "(forward, turn) arcs of a differential-drive base that cannot move sideways: the distance driven along the heading in metres and the heading change in radians, left positive"
action_channels:
  - {name: forward, unit: m, family: waypoint}
  - {name: turn, unit: rad, family: waypoint}
state_channels:
  - {name: x, unit: m, family: base_pose}
  - {name: y, unit: m, family: base_pose}
  - {name: yaw, unit: rad, family: base_pose}
description: Simulated differential-drive indoor base with an ego camera (no sideways motion); x, y, yaw are odometry relative to the start pose.
