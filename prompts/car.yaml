# Car for road navigation: (dx, dy, dtheta) waypoints in the vehicle frame, bird's-eye raster input.
name: car
robot_tag: car
kind: navigation
arms: none
waist: false
mobile_base: false
control_frequency_hz: 2
chunk_size: 8
cameras: [bev]
navigation:
  waypoint_convention: "(dx, dy, dtheta) relative to the current pose in the vehicle frame, x forward, y left, in metres and radians"
action_channels:
  - {name: dx, unit: m, family: waypoint}
  - {name: dy, unit: m, family: waypoint}
  - {name: dtheta, unit: rad, family: waypoint}
state_channels:
  - {name: speed, unit: m/s, family: base_velocity}
  - {name: yaw_rate, unit: rad/s, family: base_velocity}
description: A road vehicle driven by waypoints (highway-env, SUMO).
