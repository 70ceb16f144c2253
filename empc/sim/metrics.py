"""Tracking metrics of a closed-loop run (seed 002's: rise, settling, overshoot, undershoot, final error),
and the agreement of two controllers' inputs along one run."""

from __future__ import annotations

import math

import numpy as np

from empc.sim.scenarios import DISTURBANCE_TIME, SAME_INSTANT

#: The pendulum has fallen once |phi| reaches this (rad): 90 degrees from the upright.
FALL_ANGLE = math.pi / 2


#: Settling bands, as fractions of the step size.
SETTLING_BANDS = (0.02, 0.05)

#: Rise time is measured between these fractions of the step.
RISE_FROM, RISE_TO = 0.1, 0.9


#: The wrong-way undershoot is looked for until the output first reaches this fraction of the step.
UNDERSHOOT_UNTIL = 0.5


#: The error at the end is the mean |position - reference| over this last stretch of the run, s.
FINAL_WINDOW = 1.0




def tracking_metrics(t, reference, position, angle, u, steps, *, duration, sample_time,
                     disturbance_time=DISTURBANCE_TIME, fall_time=None) -> dict:
    """Tracking metrics of a run (arrays at the samples; the run may end early at a fall).

    Each reference change is a step from the previous value to the new one; its window runs from the
    change to the next change (or the end of the run). The disturbance window runs from
    ``disturbance_time`` to the next reference change after it (or the end). A metric whose window reaches
    past the fall is None (the pendulum is down: the numbers would be garbage), except a step's rise time
    and undershoot when they were complete before the fall; a metric is also None when its level is never
    reached (rise) or the output never settles inside the window.

    Returns
    -------
    dict
        pendulum ("up" or "fell at t = ... s"), pendulum_up, fall_time, max_angle_deg (up to the fall),
        steps (per reference change: time, from, to, rise_time, settling_2, settling_5, overshoot,
        undershoot; times in s after the change, overshoot and the wrong-way undershoot in % of the step),
        iae (integral of |position - reference|, m s, over the run), max_abs_u (N, up to the fall),
        disturbance_peak (max |position - reference| in the disturbance window, m), final_error (mean
        |position - reference| over the last :data:`FINAL_WINDOW` s, m).
    """
    t, reference, position = (np.asarray(a, float) for a in (t, reference, position))
    angle, u = np.asarray(angle, float), np.asarray(u, float)
    eps = SAME_INSTANT * sample_time
    end = duration + eps
    up = fall_time is None
    usable_until = end if up else fall_time       # metrics need their window to end before this

    changes = [(time, value) for time, value in steps]
    step_metrics = []
    for i in range(1, len(changes)):
        t0, r_old, r_new = changes[i][0], changes[i - 1][1], changes[i][1]
        t1 = changes[i + 1][0] if i + 1 < len(changes) else duration
        entry = {"time": t0, "from": r_old, "to": r_new, "rise_time": None, "settling_2": None,
                 "settling_5": None, "overshoot": None, "undershoot": None}
        if r_new != r_old and t0 < usable_until:
            last = i + 1 == len(changes)
            inside = (t >= t0 - eps) & ((t <= t1 + eps) if last else (t < t1 - eps))
            entry.update(_step_metrics(t[inside], position[inside], t0, r_old, r_new,
                                       complete=t1 <= usable_until))
        step_metrics.append(entry)

    error = np.abs(position - reference)
    later = [time for time, _ in changes if time > disturbance_time + eps]
    d_end = later[0] if later else duration
    disturbance_peak = None
    if d_end <= usable_until:
        window = (t >= disturbance_time - eps) & (t < d_end - eps if later else t <= end)
        disturbance_peak = float(np.max(error[window])) if np.any(window) else None
    final_error = iae = None
    if up:
        final = t >= duration - FINAL_WINDOW - eps
        final_error = float(np.mean(error[final]))
        iae = float(np.sum(error) * sample_time)
    return {
        "pendulum": "up" if up else f"fell at t = {fall_time:.2f} s",
        "pendulum_up": up,
        "fall_time": None if up else float(fall_time),
        "max_angle_deg": float(np.degrees(np.max(np.abs(angle)))) if angle.size else 0.0,
        "steps": step_metrics,
        "iae": iae,
        "max_abs_u": float(np.max(np.abs(u))) if u.size else 0.0,
        "disturbance_peak": disturbance_peak,
        "final_error": final_error,
    }


def _step_metrics(t, y, t0, r_old, r_new, complete=True) -> dict:
    """Rise, settling, overshoot and undershoot of one step, from the samples of its window.

    ``complete`` False: the run ends (the pendulum fell) inside the window. Then only what happened before
    the fall is given: the rise time if both levels were reached, the undershoot if the output got to
    :data:`UNDERSHOOT_UNTIL` of the step; settling and overshoot need the whole window and are None.
    """
    result = {}
    if not t.size:
        return result
    size = r_new - r_old
    progress = (y - r_old) / size                 # 0 before the step, 1 on the new reference
    t_from = _first_crossing(t, progress, RISE_FROM)
    t_to = _first_crossing(t, progress, RISE_TO)
    result["rise_time"] = None if t_from is None or t_to is None else float(t_to - t_from)
    reached = np.nonzero(progress >= UNDERSHOOT_UNTIL)[0]
    if reached.size or complete:
        before = progress[:reached[0] + 1] if reached.size else progress
        result["undershoot"] = float(max(0.0, -np.min(before)) * 100.0)
    if complete:
        for band in SETTLING_BANDS:
            settled = _settling_time(t, progress, band)
            result[f"settling_{round(band * 100)}"] = None if settled is None else float(settled - t0)
        result["overshoot"] = float(max(0.0, np.max(progress) - 1.0) * 100.0)
    return result


def _first_crossing(t, progress, level):
    """First time progress reaches level, linearly interpolated between samples; None if never."""
    above = np.nonzero(progress >= level)[0]
    if not above.size:
        return None
    j = above[0]
    if j == 0:
        return float(t[0])
    p0, p1 = progress[j - 1], progress[j]
    return float(t[j - 1] + (level - p0) / (p1 - p0) * (t[j] - t[j - 1]))


def _settling_time(t, progress, band):
    """Time from which |progress - 1| stays <= band until the window ends (interpolated at the last
    exit of the band); None when the last sample is outside."""
    deviation = np.abs(progress - 1.0)
    outside = np.nonzero(deviation > band)[0]
    if not outside.size:
        return float(t[0])
    j = outside[-1]
    if j == len(t) - 1:
        return None
    d0, d1 = deviation[j], deviation[j + 1]
    return float(t[j] + (d0 - band) / (d0 - d1) * (t[j + 1] - t[j]))


def worst_step(metrics, key):
    """The worst value of a per-step metric over a run's steps (largest; None if any step has None)."""
    values = [s[key] for s in metrics["steps"]]
    if not values or any(v is None for v in values):
        return None
    return max(values)


def input_agreement(run, reference_run) -> dict:
    """How closely a run's inputs follow a reference run's (same scenario and seed).

    Returns
    -------
    dict
        max_du: max |u - u_reference| over the samples both runs have; max_du_inside: the same over the
        samples before either controller first reports a status other than 0 (theta left Theta_f, where
        the explicit law's fallback and the online QP differ by design; after that the loops diverge);
        samples, samples_inside.
    """
    n = min(len(run.u), len(reference_run.u))
    du = np.abs(run.u[:n] - reference_run.u[:n])
    off = np.nonzero((run.status[:n] != 0) | (reference_run.status[:n] != 0))[0]
    m = int(off[0]) if off.size else n
    return {"max_du": float(np.max(du)) if n else 0.0, "max_du_inside": float(np.max(du[:m])) if m else 0.0,
            "samples": n, "samples_inside": m}
