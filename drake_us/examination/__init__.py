"""The examination benchmark (issue 12): episodes of volunteer × placement, scored from the
simulator's ground truth.

* ``placements``: seeded start placements of the probe on the skin and the arm's reach of them.
* ``benchmark``: episodes, presets, the fan-out and the table; the scores themselves
  (long-axis and short-axis views acquired, sweep coverage, aggregation with 95 % intervals)
  are ``drake_us.views``, a lower layer, so that ``run_scan`` reports them too.

Layer: with ``scan`` and ``evaluation`` (it uses ``station`` for the arm's IK). The scores are
labels and anatomy: never an input to a learned policy.
"""
