"""The fault campaign: its table of rows, the injections, one run and its verdict.

``table.FAULTS`` is the table (`turner bench faults`), ``campaign`` runs it,
``run`` runs one row on a fresh stack and judges it, ``inject`` holds the
injections, ``vocabulary`` what a row is; the rows live in ``rows``,
``guard``, ``program``, ``socketcan`` and ``comm``; ``opcua_attacks`` the
misbehaving OPC-UA clients.
"""
