# The whole graph on the simulated plant: drivers, PDE controller, SAC planner
# (10 Hz, ONNX policy) and the bag recorder. Send a target with
# /target_angle (std_msgs/Float64, rad). `flexarm demo` runs this graph.
description: sim_control + SAC planner + recorder
extends: sim_control
nodes:
  - name: sac_planner
    package: flexarm_planner
    executable: sac_planner
    parameters: [flexarm_planner/config/planner.yaml]
    required: true
  # Losing the recorder must not stop the arm mid-move: reported, not required.
  - name: recorder
    package: flexarm_bag
    executable: recorder
    parameters: [flexarm_bag/config/recorder.yaml]
    required: false
