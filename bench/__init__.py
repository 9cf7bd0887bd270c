"""The hardware-in-loop bench: the whole stack as real processes, driven and judged.

The stack of processes on a loopback or SocketCAN bus (``stack``, ``procs``,
``observe``), the scenarios and their runner (``scenario``, ``runner``,
``commands``, ``paths``), the windrow, guard and compost runs (``windrow``,
``guard_bench``, ``compost_season``, ``compost_stack``, ``compost_page``), the
fault campaign (``faults/``) and the analysis of a run (``analysis/``), the
bus witness (``canlog``), the VM with a CAN kernel (``vm``, ``socketcan_checks``)
and a private PostgreSQL (``pg_cluster``). The simulated machine it drives is
sim/; the benchmarks are benchmarks/.
"""
