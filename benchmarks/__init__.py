"""The benchmarks: each module measures one part and returns its JSON object.

``scan`` (the PLC program and the runtime's scan), ``opcua`` (OPC-UA command
latency, scan jitter under writes), ``metrics`` (scan jitter while /metrics is
scraped), ``can`` (codec rates, bus load, the link's cost), ``nav`` (EKF and
tracker step times), ``mpc`` (the MPC against the path tracker), ``compost``
(the plant server and the uplink), ``windrows`` (detection's runtime and
memory), ``guard`` (the protective field's time per frame) and ``mutation``
(mutation testing of safety/ and the PLC program). `turner perf <name>` and
`turner safety mutate` (turner/) parse the options and print the result.
White-box benchmarks import what they measure; tests/test_layers.py lists them.
"""
