"""Checks: arrangement answers (arrangement.py) and dataset invariants (dataset.py)."""
