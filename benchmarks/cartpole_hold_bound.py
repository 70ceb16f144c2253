"""Can ±2 N hold the cart-pole of Özgür et al. (2022) when the 1 N push arrives during a reversal?

An optimal-control bound on the linearised plant (eq. 7, zero-order hold at 0.05 s): the cart cruises
towards -x at speed v, upright, with the force that holds that speed (-10 v N of friction). The +1 N
push starts; the controller keeps its cruise force for ``unaware`` samples (a disturbance estimate needs
about two samples to form), then any force sequence may follow. Printed: the smallest force bound with
which the pendulum can still be brought to rest with |angle| <= 0.35 rad within 6 s (an LP/QP solved by
clarabel). Above 2 N, no controller with the ±2 N limit can hold the pendulum. Run on demand:
``python benchmarks/cartpole_hold_bound.py``.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np

from empc.plant.model import CARTPOLE_DEFAULTS, cartpole_linearisation, zero_order_hold

TS, PUSH, HORIZON, ANGLE = 0.05, 1.0, 6.0, 0.35
A, B = zero_order_hold(*cartpole_linearisation(CARTPOLE_DEFAULTS), TS)
B = B[:, 0]


def force_needed(x0):
    """Smallest max |u| that brings x0 to rest (velocity, angle, rate 0) under the push."""
    K = int(HORIZON / TS)
    u, x, bound = cp.Variable(K), cp.Variable((4, K + 1)), cp.Variable()
    constraints = [x[:, 0] == x0, cp.abs(u) <= bound, cp.abs(x[2, :]) <= ANGLE, x[1:, K] == 0]
    constraints += [x[:, k + 1] == A @ x[:, k] + B * (u[k] + PUSH) for k in range(K)]
    problem = cp.Problem(cp.Minimize(bound), constraints)
    problem.solve(solver=cp.CLARABEL)
    return problem.value


def main():
    speeds = [0.0, 0.02, 0.04, 0.06, 0.07, 0.08, 0.10]
    print("force (N) needed to hold the pendulum after the push, by cruise speed towards -x (m/s)")
    print("| samples unaware | " + " | ".join(f"v = {v:.2f}" for v in speeds) + " |")
    print("|---|" + "---|" * len(speeds))
    for unaware in range(5):
        row = []
        for v in speeds:
            x = np.array([0.0, -v, 0.0, 0.0])
            for _ in range(unaware):
                x = A @ x + B * (-10.0 * v + PUSH)       # cruise force held, the push acting
            row.append(f"{force_needed(x):.2f}")
        print(f"| {unaware} | " + " | ".join(row) + " |", flush=True)


if __name__ == "__main__":
    main()
