"""Simulated plant of the rig that emulates its hardware at the wire (CAN via socketcand, tracker over TCP/serial)."""
