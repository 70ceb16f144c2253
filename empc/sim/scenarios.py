"""The closed-loop scenarios of seed 002 (Table 2): the reference sequences, the force disturbance, and
the measurement noise on the angle reading."""

from __future__ import annotations

import math

from empc.errors import EmpcError


class SimulationError(EmpcError, ValueError):
    """A simulation cannot be set up: the spec's plant is not the cart-pole, an unknown scenario, ..."""


#: Two times closer than this fraction of a sample are the same instant (k Ts vs an event time).
SAME_INSTANT = 1e-6


#: Length of every run, s.
DURATION = 25.0


#: The force disturbance on the cart (N) and when it starts (s).
DISTURBANCE_FORCE = 1.0


DISTURBANCE_TIME = 7.0


#: Power (two-sided PSD, rad^2 s) of the band-limited white noise on the angle reading.
NOISE_POWER = 1e-9


#: Reference sequences (paper, Table 2): (time, value) pairs, the reference held between them.
SCENARIOS = {
    "step": ((0.0, 0.0), (1.0, 0.2)),
    "oscillating": ((0.0, 0.0), (1.0, 0.15), (6.0, -0.15), (11.0, 0.15), (16.0, -0.15)),
}


def reference_steps(scenario) -> tuple[tuple[float, float], ...]:
    """The (time, value) pairs of a named reference sequence."""
    try:
        return SCENARIOS[scenario]
    except (KeyError, TypeError):
        raise SimulationError(f"unknown scenario {scenario!r}: expected one of "
                              f"{', '.join(SCENARIOS)}") from None


def reference_at(scenario, t, sample_time=1.0):
    """The reference of a scenario at time t (an event at time s counts from t >= s)."""
    value = 0.0
    for time, v in reference_steps(scenario):
        if t >= time - SAME_INSTANT * sample_time:
            value = v
    return value


def angle_noise_std(sample_time, power=NOISE_POWER) -> float:
    """Standard deviation of band-limited white noise of the given power sampled every Ts: sqrt(power / Ts)."""
    return math.sqrt(power / sample_time)
