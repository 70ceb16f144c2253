"""The multiparametric QP in empc's one standard form (docs/design.md, the form of ParametricDAQP):

    minimise over z   1/2 z'Hz + (f + F theta)'z
    subject to        A z <= b + B theta,        lb <= theta <= ub.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from empc.errors import MPQPError

_FIELDS = ("H", "f", "F", "A", "b", "B", "lb", "ub")


class MPQP:
    """An mpQP, validated on construction; arrays are read-only float64 copies.

    Parameters
    ----------
    H : (n_z, n_z) symmetric positive definite
    f : (n_z,)
    F : (n_z, n_theta)
    A : (m, n_z)
    b : (m,)
    B : (m, n_theta)
    lb, ub : (n_theta,), lb < ub, finite
    """

    def __init__(self, H, f, F, A, b, B, lb, ub):
        H, f, F, A, b, B, lb, ub = (np.array(v, dtype=float) for v in (H, f, F, A, b, B, lb, ub))
        f, b, lb, ub = (v.reshape(-1) if v.ndim == 2 and 1 in v.shape else v for v in (f, b, lb, ub))
        if H.ndim != 2 or H.shape[0] != H.shape[1] or H.shape[0] == 0:
            raise MPQPError(f"H must be a non-empty square matrix, got shape {H.shape}")
        n_z = H.shape[0]
        if lb.ndim != 1 or lb.shape != ub.shape or lb.size == 0:
            raise MPQPError(f"lb and ub must be vectors of one length n_theta >= 1, got {lb.shape} and {ub.shape}")
        n_theta = lb.size
        if A.size == 0:
            A = A.reshape(0, n_z)
        m = A.shape[0] if A.ndim == 2 else -1
        if b.size == 0:
            b = b.reshape(0)
        if B.size == 0:
            B = B.reshape(m if m >= 0 else 0, n_theta)
        expected = {"f": (n_z,), "F": (n_z, n_theta), "A": (m, n_z), "b": (m,), "B": (m, n_theta)}
        for name, value in zip(("f", "F", "A", "b", "B"), (f, F, A, b, B)):
            if value.shape != expected[name] or m < 0:
                raise MPQPError(f"{name} must have shape {expected[name]}, got {value.shape}")
        for name, value in zip(_FIELDS, (H, f, F, A, b, B, lb, ub)):
            if not np.all(np.isfinite(value)):
                raise MPQPError(f"{name} has non-finite entries (NaN or Inf)")
        asym = np.max(np.abs(H - H.T))
        if asym > 1e-10 * max(1.0, np.max(np.abs(H))):
            raise MPQPError(f"H is not symmetric (max |H - H'| = {asym:.3g})")
        H = 0.5 * (H + H.T)
        eig = np.linalg.eigvalsh(H)
        if eig[0] <= 1e-14 * max(1.0, eig[-1]):
            raise MPQPError(f"H is not positive definite (smallest eigenvalue {eig[0]:.3g}, largest {eig[-1]:.3g})")
        if np.any(lb >= ub):
            i = int(np.argmax(lb >= ub))
            raise MPQPError(f"parameter box is empty: lb[{i}] = {lb[i]:.6g} >= ub[{i}] = {ub[i]:.6g}")
        for name, value in zip(_FIELDS, (H, f, F, A, b, B, lb, ub)):
            value.setflags(write=False)
            setattr(self, name, value)

    @property
    def n_z(self) -> int:
        return self.H.shape[0]

    @property
    def n_theta(self) -> int:
        return self.lb.size

    @property
    def n_constraints(self) -> int:
        return self.A.shape[0]

    @property
    def condition_number(self) -> float:
        """cond(H), the ratio of its extreme eigenvalues."""
        eig = np.linalg.eigvalsh(self.H)
        return float(eig[-1] / eig[0])

    def save(self, path) -> None:
        """Write the eight arrays to an ``.npz`` file."""
        np.savez(Path(path), **{name: getattr(self, name) for name in _FIELDS})

    @classmethod
    def load(cls, path) -> "MPQP":
        """Read an mpQP written by :meth:`save`."""
        with np.load(Path(path)) as data:
            missing = [name for name in _FIELDS if name not in data]
            if missing:
                raise MPQPError(f"{path}: missing arrays {', '.join(missing)}")
            return cls(*(data[name] for name in _FIELDS))

    def __repr__(self) -> str:
        return f"MPQP(n_z={self.n_z}, n_constraints={self.n_constraints}, n_theta={self.n_theta})"
