"""Evaluations that drive the sim's internals (its IK, its ground truth), registered with
``feedd eval`` under the entry-point group ``feedd.evaluations`` (pyproject.toml)."""
