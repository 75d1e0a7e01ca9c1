"""The soak benchmark's parts (benchmarks/bench_soak.py is the entry): driving the graph
(:mod:`soak.driver`), checking the bag against what was received (:mod:`soak.bag_check`),
and the results file and its summary (:mod:`soak.report`)."""
