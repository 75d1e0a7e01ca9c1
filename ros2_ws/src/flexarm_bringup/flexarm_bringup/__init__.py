"""Launch files, graph configs, the flexarm command (launcher, recorder, replay, analysis, reproduce)."""
