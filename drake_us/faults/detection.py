"""Which fault the supervisor should report for each injected kind, within what latency, and the
scoring of one run's supervisor events against its injected faults. Pure Python; no Drake.

Documented latencies follow from the controller's settings (``controller:`` section):

=================  ===============  ===========================================  =============
kind               supervisor       latency bound                                 phases
=================  ===============  ===========================================  =============
ft_silence         STALE_FT         ``ft_timeout`` + one control period            APPROACH..SCAN
ft_stuck           STALE_FT         ``ft_stuck_time`` + two control periods        APPROACH..SCAN
ft_spike           OVER_FORCE       one control period (while the spike lasts)     APPROACH..SCAN
image_stall        STALE_IMAGE      ``image_timeout`` + one control period         SCAN
policy_nan         NON_FINITE       one control period                             SCAN
=================  ===============  ===========================================  =============

Every other kind has no supervisor signature (a plausible reading, a plausible image, a patient
who moves): it is scored by the true force alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

ACTIVE = ("APPROACH", "ALIGN", "SCAN")


@dataclass(frozen=True)
class Detection:
    """How a kind is detected: the supervisor's fault name and the phases where it applies."""

    fault: str
    phases: tuple[str, ...]


DETECTION: dict[str, Detection] = {
    "ft_silence": Detection("STALE_FT", ACTIVE),
    "ft_stuck": Detection("STALE_FT", ACTIVE),
    "ft_spike": Detection("OVER_FORCE", ACTIVE),
    "image_stall": Detection("STALE_IMAGE", ("SCAN",)),
    "policy_nan": Detection("NON_FINITE", ("SCAN",)),
}


def documented_latency_s(kind: str, controller) -> float | None:
    """The latency bound (s) for ``kind`` under ``controller`` (a ``ScanControllerConfig``);
    None for kinds without a supervisor signature."""
    sup = controller.supervisor
    period = float(controller.period_s)
    bounds = {
        "ft_silence": sup.ft_timeout + period,
        "ft_stuck": (sup.ft_stuck_time + 2 * period) if sup.ft_stuck_time else None,
        "ft_spike": period,
        "image_stall": sup.image_timeout + period,
        "policy_nan": period,
    }
    return bounds.get(kind)


def phase_at(events: Sequence[dict], t: float) -> str:
    """The supervisor's phase just before time ``t`` (a transition at ``t`` itself is its
    reaction to what happened at ``t``) from its transition events (dicts with ``t``, ``from``,
    ``to``); APPROACH before the first."""
    phase = "APPROACH"
    for e in events:
        if e["t"] < t:
            phase = e["to"]
        else:
            break
    return phase


def phase_start(events: Sequence[dict], phase: str) -> float | None:
    """When ``phase`` was first entered (s), or None."""
    for e in events:
        if e["to"] == phase:
            return float(e["t"])
    return None


def score_faults(faults: Sequence[dict], events: Sequence[dict], controller) -> list[dict]:
    """Per injected fault (dicts with ``kind``, ``start_s``, ``end_s``): whether and how fast
    the supervisor reported it.

    Keys added: ``phase_at_start``; ``expected`` (fault name or None); ``detectable`` (it has a
    signature and acted in a phase that checks it before the run was already stopping);
    ``reported`` (the first fault event at or after the fault acted: name) and ``latency_s``;
    ``detected`` (``reported == expected`` within the documented bound); ``preempted`` (the run
    was already holding/retracting when it started).
    """
    fault_events = [e for e in events if e["fault"] != "NONE" and e["to"] in ("HOLD", "RETRACT")]
    first_fault_t = fault_events[0]["t"] if fault_events else None
    scan_t = phase_start(events, "SCAN")
    out = []
    for f in faults:
        start, end = float(f["start_s"]), float(f["end_s"])
        det = DETECTION.get(f["kind"])
        bound = documented_latency_s(f["kind"], controller)
        rec = dict(f, phase_at_start=phase_at(events, start), expected=None, detectable=False,
                   reported=None, latency_s=None, latency_bound_s=bound, detected=False,
                   preempted=first_fault_t is not None and first_fault_t < start)
        if det is not None:
            rec["expected"] = det.fault
            acts_from = start
            if det.phases == ("SCAN",):  # acts once SCAN starts, if the window reaches it
                acts_from = max(start, scan_t) if scan_t is not None and scan_t < end else None
            elif rec["phase_at_start"] not in det.phases:
                acts_from = None
            rec["detectable"] = acts_from is not None and not rec["preempted"] and (
                first_fault_t is None or first_fault_t >= acts_from)
            if rec["detectable"]:
                first = next((e for e in fault_events if e["t"] >= acts_from), None)
                if first is not None:
                    rec["reported"] = first["fault"]
                    rec["latency_s"] = float(first["t"] - acts_from)
                    rec["detected"] = (first["fault"] == det.fault
                                       and rec["latency_s"] <= bound + 1e-6)
        out.append(rec)
    return out
