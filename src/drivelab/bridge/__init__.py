"""A bridge to the Udacity simulator's socket protocol, in both directions.

- :mod:`drivelab.bridge.server` — ``drivelab serve``: any drivelab pilot stands in for drive.py,
  for the Unity simulator or any client of its dialect;
- :mod:`drivelab.bridge.client` — ``drivelab connect``: the embedded simulator as a client that
  speaks exactly what the Unity simulator speaks, so any drive.py-compatible server drives
  drivelab's tracks and gets the evaluator's table;
- :mod:`drivelab.bridge.protocol` — the dialect itself, as pure functions.

Nothing is imported here, so that the command line starts fast.
"""
