"""Experiments on the whole rig in one process (ROS-free): the deployed loop, evaluation, reproduction."""
