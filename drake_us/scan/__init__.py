"""The closed-loop scan (the user's main job, ``sims/run_scan.py``).

- :mod:`~drake_us.control.targets`: smoothing of the policy's targets before the MPC (numpy)
- :mod:`~drake_us.scan.metrics`: tracking, safety, image and distribution metrics (numpy)
- :mod:`~drake_us.scan.recording`: signal loggers and the MP4 frame recorder
- :mod:`~drake_us.scan.outputs`: HDF5 time series, PNG plots, metrics.json
- :mod:`~drake_us.scan.run`: ``run_scan(ScanOptions)`` and the command line

The Drake systems and the ``AddSkillScanController`` helper are in ``drake_us.systems``
(``skills``, ``controller``, ``scan``); docs/scan.md documents ports and usage.
"""
