# Profile `lockstep` (graph sim_full_lockstep): the planner runs on the plant's /clock and
# (tick_source: sensor, deciding on the sample of each 0.1 s instant, is available; on a loaded
# machine it let the fault suite's moves start late, so the timer stays the default.)
/**:
  ros__parameters:
    use_sim_time: true

