"""Drivers of the rig: CAN encoder and load cell, laser-tracker bridge, servo-valve output; the wire formats."""
