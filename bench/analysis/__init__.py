"""A run, afterwards: its metrics, figures and report, from what it left on disk.

``metrics`` (the truth CSV, the bus log, the commands and the path on one
time axis), ``plots`` and ``report`` (summary.json and its checks) for every
scenario; ``follow`` (a follow log replayed and judged), ``windrow_metrics``
and ``windrow_plots`` for the windrow job; ``guard_metrics`` and
``guard_checks`` for the protective field's runs; ``gnss_plot`` the GNSS
error model beside its published figures.
"""
