"""The protective field's process: a node beside the PLC, like navigation.

``cycle`` (the process: its bus, the reader thread, the 50 ms verdict cycle,
the console), ``node`` (the state between frames: CAN in, LiDAR frames in,
the verdict), ``frames`` (the LiDAR input thread), ``status`` (Guard_Status
with its E2E protection), ``log`` (one CSV row per frame) and ``field`` (the
protective field from the configuration). The judging itself is pure, in
safety/protective_field.py; `turner guard` (turner/guard.py) parses the
arguments and runs ``cycle``.
"""
