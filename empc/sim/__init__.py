"""Closed-loop simulation: the nonlinear cart-pole of seed 002, its scenarios, and their metrics."""
