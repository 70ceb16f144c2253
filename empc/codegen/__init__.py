"""Code generation: a tree and an estimator rendered through the templates, the manifest, and the
output folder written atomically."""
