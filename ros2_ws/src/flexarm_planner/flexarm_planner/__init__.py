"""10 Hz SAC motion planner (ONNX/torch), CPT and input-shaping baselines, training environment and training."""
