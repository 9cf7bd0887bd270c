"""The site's configuration: the sections every process reads (siteconf/config.py).

A package of its own below nav, bench, gateway and plc, so that reading the
machine's geometry or the bus to open never imports the PLC.
"""
