# Profile `lockstep` (graph sim_full_lockstep): the planner runs on the plant's /clock.
/**:
  ros__parameters:
    use_sim_time: true
