"""The examination benchmark (issue 12): episodes of volunteer × placement, scored from the
simulator's ground truth.

* ``placements``: seeded start placements of the probe on the skin and the arm's reach of them.
* ``scores``: per-episode ground-truth scores (long-axis and short-axis views acquired, sweep
  coverage of the kidney) and their aggregation over episodes with 95 % intervals.

Layer: with ``scan`` and ``evaluation`` (it uses ``station`` for the arm's IK). The scores are
labels and anatomy: never an input to a learned policy.
"""
