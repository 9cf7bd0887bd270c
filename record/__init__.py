"""Recording of a run as MCAP: the channel names, their schemas, the writer and reader.

A contract like sensing/: every process that reads a sensor or a bus writes
its channels through ``record.writer.Recorder``; replay (nav/replay.py,
guard/replay.py), export (record/ros2.py) and the Foxglove layout read the
same names from ``record.channels``. Raw channels keep the bytes the sensors
sent with their receive time, so a recording can be decoded again by a later
decoder; derived channels use Foxglove's schemas where one exists and the
project's own JSON schemas (record/schemas/) where none does.
"""
