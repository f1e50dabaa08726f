"""The fault campaign: seeded runs of the closed-loop scan with injected faults, scored by the
TRUE contact force on the patient (docs/reliability.md).

* ``drake_us.faults.run``: one run (``build_fault_diagram``, ``simulate_fault_run``,
  ``fault_run_metrics``).
* ``drake_us.faults.detection``: which supervisor fault each kind should raise, its documented
  latency, the scoring of a run's events.
* ``drake_us.faults.campaign``: drawing runs, fanning them out, ``results.json``/``results.md``
  and reproducers (``drake-us faults``).

The faults themselves (typed config, numerics) are ``drake_us.control.faults``; the injection
system ``drake_us.systems.faults``; the patient's ``drake_us.station.faults``.
"""

from drake_us.faults.campaign import CampaignOptions, draw_runs, run_campaign, run_one
from drake_us.faults.detection import DETECTION, documented_latency_s
from drake_us.faults.run import build_fault_diagram, fault_run_metrics, simulate_fault_run

__all__ = ["CampaignOptions", "DETECTION", "build_fault_diagram", "documented_latency_s",
           "draw_runs", "fault_run_metrics", "run_campaign", "run_one", "simulate_fault_run"]
