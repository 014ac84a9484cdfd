"""Viewer outputs of a replay or a live run.

- ``rerun``: singular-value trends, statistic, alarms and isolation to Rerun (save, serve, spawn, connect),
  with the default blueprint.
- ``rerun_viewer``: starting and stopping Rerun's own viewer processes.
- ``foxglove``: the live Foxglove WebSocket server.

Layer rule (enforced by tests/test_layers.py): sinks import only ``config``, ``errors`` and ``results``
from the package, never ``io``, ``detect``, ``engine``, ``models``, ``replay`` or ``commands``.
"""
