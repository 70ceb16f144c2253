"""Verification: the generated controller against the same MPC solved online as a QP."""
