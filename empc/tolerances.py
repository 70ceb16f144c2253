"""Numerical tolerances, named in one place.

All are absolute and apply to data that empc has scaled first: region half-spaces have unit-norm
normals, the mpQP has H scaled to unit largest diagonal entry. Changing one here changes it everywhere.
"""

#: A half-space row whose normal has 2-norm below this is treated as constant (0 <= e or infeasible).
ZERO_ROW = 1e-10

#: Two unit-normal half-spaces are the same hyperplane when normals and offsets agree to this.
SAME_HYPERPLANE = 1e-9

#: A region is full-dimensional when its Chebyshev ball has at least this radius.
MIN_RADIUS = 1e-9

#: A half-space is redundant in a region when it cannot be violated by more than this.
REDUNDANCY = 1e-9

#: Rank decisions on active-set constraint rows (unit norm): a row lies in the span of others when its
#: distance to that span is below this; also the sign threshold of its coefficients there.
RANK = 1e-8

#: A constraint counts as active at a QP solution when its slack (scaled) is below this.
ACTIVE = 1e-7

#: A multiplier from NNLS counts as positive (the constraint is in the active set) above this.
MULTIPLIER = 1e-12

#: The QP stays feasible beyond a facet when an LP can move this far past it (scaled units).
DEPTH = 1e-7

#: Feasibility and optimality tolerance handed to the LP solver.
LP = 1e-9

#: Step beyond a facet, relative to the parameter box width, for the point-based fallback.
STEP = 1e-5

#: Smallest such step before a facet is given up as numerically unresolvable.
MIN_STEP = 1e-9

#: locate(): a point is inside a region when no facet is violated by more than this.
LOCATE = 1e-8

#: Two affine laws are the same when their coefficients agree to this (relative to their size).
SAME_LAW = 1e-9

#: Default tolerance of verification against the online QP (inputs, absolute).
VERIFY = 1e-6

#: Coverage certificate: facet pieces whose inscribed ball (within the facet) is at most this are
#: not examined.
COVERAGE = 1e-7

#: Coverage certificate: a region's vertex lies on a facet when it is this close to its hyperplane, and
#: vertices are used only if all satisfy the region's half-spaces to this.
VERTEX = 1e-9

#: Coverage certificate: a region is relaxed by this when removed from a facet piece: covered means
#: within locate()'s tolerance of a region (at near-tangent facets a tighter slack leaves slivers
#: that are covered only in that sense).
COVER_SLACK = LOCATE

#: Coverage certificate: a region's facet within this of the facet being covered (normal and offset,
#: opposite orientation) is the same hyperplane: facets computed from different active sets agree only
#: to rounding. Likewise a region covers a point y of the facet when each of its rows holds somewhere on
#: the segment from y to y + this along the facet's normal (each row relaxed by this times its component
#: against the normal), the depth ``DEPTH`` at which Theta_f is looked for beyond a facet. It bounds the
#: width of a hole the certificate can miss.
COVER_OFFSET = 1e-7

#: Closed-loop certificate: a region's successor counts as inside Theta_f when it exceeds no row of
#: Theta_f (unit-norm, scaled parameters) by more than this.
INVARIANCE = 1e-7
