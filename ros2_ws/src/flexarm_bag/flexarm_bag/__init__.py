"""rosbag2 I/O of the graph: the recorder node and its core, the bag reader and writer, replay."""
