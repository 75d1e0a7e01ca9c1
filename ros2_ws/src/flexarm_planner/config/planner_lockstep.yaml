# Profile `lockstep` (graph sim_full_lockstep): the planner runs on the plant's /clock and
# decides on the sample of each 0.1 s instant (the lock-step plant does not wait for it).
/**:
  ros__parameters:
    use_sim_time: true
    tick_source: sensor
