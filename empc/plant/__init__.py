"""The plant: its linear model (built-in cart-pole or given matrices, discretised) and the estimator."""
