# The simulated mobile base of uvla/MobileNav-v0 (envs/mujoco/mobile_nav.xml): an omnidirectional
# base that follows one (dx, dy, dtheta) waypoint per step with a PD controller, at 4 Hz.
name: sim_base
robot_tag: sim_base
kind: navigation
arms: none
waist: false
mobile_base: true
control_frequency_hz: 4
chunk_size: 8
cameras: [ego]
navigation:
  waypoint_convention: "(dx, dy, dtheta) relative to the current pose in the robot's ground frame, x forward, y left, in metres and radians"
action_channels:
  - {name: dx, unit: m, family: waypoint}
  - {name: dy, unit: m, family: waypoint}
  - {name: dtheta, unit: rad, family: waypoint}
state_channels:
  - {name: x, unit: m, family: base_pose}
  - {name: y, unit: m, family: base_pose}
  - {name: yaw, unit: rad, family: base_pose}
description: Simulated omnidirectional indoor base with an ego camera; x, y, yaw are odometry relative to the start pose.
