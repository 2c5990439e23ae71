"""One module per evaluation, each defining ``EVALUATION`` (feedd/eval/registry.py finds them)."""
