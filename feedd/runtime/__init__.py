"""The flow-agnostic runtime: machine, router, supervisor, control loop, perception, status."""
