# The car of uvla/SumoDrive-v0 (SUMO grid town through libsumo): one (dx, dy, dtheta) waypoint
# per 0.5 s step of the simulation, placed with vehicle.moveToXY, seen from a bird's-eye raster.
name: sumo_car
robot_tag: sumo_car
kind: navigation
arms: none
waist: false
mobile_base: false
control_frequency_hz: 2
chunk_size: 8
cameras: [bev]
navigation:
  waypoint_convention: "(dx, dy, dtheta) of the front bumper relative to the current pose in the vehicle frame, x forward, y left, in metres and radians"
action_channels:
  - {name: dx, unit: m, family: waypoint}
  - {name: dy, unit: m, family: waypoint}
  - {name: dtheta, unit: rad, family: waypoint}
state_channels:
  - {name: speed, unit: m/s, family: base_velocity}
  - {name: yaw_rate, unit: rad/s, family: base_velocity}
description: A car in a 4 x 4 SUMO street grid with background traffic, driven by waypoints; the image is an ego-centred, heading-up raster of roads and vehicles.
