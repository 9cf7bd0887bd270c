"""What the sensors' world and navigation agree on: the contracts below both.

Coordinate frames (``frames``), the receiver's NMEA sentences (``nmea``), the
sensors' published figures (``sensor_specs``), the LiDAR's mount
(``lidar_mount``), point-cloud and trajectory files (``cloud_io``, ``tum``)
and the windrow numbering rule (``windrow_ids``). The simulated machine
(sim/) writes them and navigation (nav/) reads them; neither imports the
other. Nothing here imports another package of the project.
"""
