"""empc: an explicit model predictive control compiler.

One function per stage (docs/design.md): ``load_spec`` -> ``build_mpqp`` -> ``solve_mpqp`` -> ``compile``.
"""

from empc.compiler import compile
from empc.errors import BudgetError, EmpcError, InfeasibleError, MPQPError, SpecError
from empc.formulation import build_mpqp
from empc.mpqp import MPQP, Partition, Region, solve_mpqp, solve_qp
from empc.spec import load_spec
from empc.version import __version__

__all__ = ["MPQP", "compile", "Partition", "Region", "BudgetError", "EmpcError", "InfeasibleError", "MPQPError",
           "SpecError", "build_mpqp", "load_spec", "solve_mpqp", "solve_qp", "__version__"]
