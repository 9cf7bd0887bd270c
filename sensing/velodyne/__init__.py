"""The Velodyne VLP-32C's wire format: its data and position packets, both sides.

``vlp32c`` the sensor's beams and firing timing (velodyne-decoder's own
calibration table), ``packets`` the bytes (the bench's encoder and the checks
a reader makes), ``stream`` the sensor's firing schedule a simulator casts and
sends, ``decoder`` packets -> frames with velodyne-decoder (counters, the
sensor's clock), ``io`` where packets come from (UDP, PCAP) and the PCAP
writer. The simulators (sim/) use the encoder side, the nodes (guard/, nav/)
the decoder side; nothing else parses a packet.
"""
