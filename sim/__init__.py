"""The simulated world that stands in for the machine.

The MCU simulator and its tracked-vehicle plant (``mcu``, ``mcu_sim``,
``plant``), the ground (``terrain``), the sensor simulators and their error
models (``sensors``, ``sensor_model``, ``gnss_errors``, the LiDAR ray caster
``lidar``), the synthetic plants and their survey (``plants``, ``survey``),
the protective field's scene (``guard_scene``), the compost probe
(``compost_probe``), the IO/operator panel (``panel``) and the CAN hub
(``hub``). It imports only the contracts (dbc, siteconf, sensing, safety's
pure functions, the gateway's contract modules, plc.emulation): replacing
the simulated machine with the real one removes this package and nothing
else changes.
"""
