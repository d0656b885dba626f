# highway-env settings of uvla/HighwayParkingEnv (merged into parking-v0's default config).
# The view is ego-centred and world-aligned; `scaling` (pixels per metre) is derived from the
# requested resolution so the image always spans `view_metres` metres.
view_metres: 40
config:
  action: {type: ContinuousAction}
  simulation_frequency: 15
  policy_frequency: 5        # one waypoint per 0.2 s, as prompts/sim_car.yaml says
  duration: 1000             # the TimeLimit of the uvla id ends episodes, not highway-env
  vehicles_count: 0
  add_walls: true
  steering_range: 0.7853981633974483
  show_trajectories: false
  offscreen_rendering: true  # draw on pygame surfaces, no window (SDL_VIDEODRIVER=dummy, not this, blacks frames)
