"""The ``flexarm`` command: launching, the demo, recording and replay, analysis, graph tools, the live view."""
