"""The evaluation harness: each named evaluation reproduces one table of the papers from the sim
(``feedd eval NAME``); see feedd/eval/registry.py."""
