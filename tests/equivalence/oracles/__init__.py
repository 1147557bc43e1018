"""Frozen copies of implementations the package replaced by fast paths, one module per stage: the
references of the equivalence tests (tests/equivalence/test_*.py)."""
