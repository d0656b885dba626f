# The car of uvla/HighwayParking-v0 (highway-env parking lot): one (dx, dy, dtheta) waypoint per
# 0.2 s in the vehicle frame, converted to acceleration and steering by a pure-pursuit controller.
name: sim_car
robot_tag: sim_car
kind: navigation
arms: none
waist: false
mobile_base: false
control_frequency_hz: 5
chunk_size: 8
cameras: [bev]
navigation:
  waypoint_convention: "(dx, dy, dtheta) of the rear axle relative to the current pose in the vehicle frame, x forward, y left, in metres and radians"
action_channels:
  - {name: dx, unit: m, family: waypoint}
  - {name: dy, unit: m, family: waypoint}
  - {name: dtheta, unit: rad, family: waypoint}
state_channels:
  - {name: speed, unit: m/s, family: base_velocity}
  - {name: yaw_rate, unit: rad/s, family: base_velocity}
description: A kinematic-bicycle car in a highway-env parking lot, seen from above (ego-centred top-down raster).
