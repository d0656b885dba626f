# Ground navigation robot (VLN style): (dx, dy, dtheta) waypoints in the robot's ground frame.
name: ground_robot
robot_tag: ground_robot
kind: navigation
arms: none
waist: false
mobile_base: true
control_frequency_hz: 2
chunk_size: 8
cameras: [ego]
navigation:
  waypoint_convention: "(dx, dy, dtheta) relative to the current pose in the robot's ground frame, x forward, y left, in metres and radians"
action_channels:
  - {name: dx, unit: m, family: waypoint}
  - {name: dy, unit: m, family: waypoint}
  - {name: dtheta, unit: rad, family: waypoint}
state_channels:
  - {name: forward_velocity, unit: m/s, family: base_velocity}
  - {name: yaw_rate, unit: rad/s, family: base_velocity}
description: A wheeled indoor robot that follows waypoints with a low-level controller.
