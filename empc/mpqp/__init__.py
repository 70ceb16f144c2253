"""Multiparametric QP: the standard form, the enumerator, and the explicit solution."""

from empc.mpqp.partition import Partition, Region
from empc.mpqp.problem import MPQP
from empc.mpqp.qp import solve_qp
from empc.mpqp.solver import solve_mpqp

__all__ = ["MPQP", "Partition", "Region", "solve_mpqp", "solve_qp"]
