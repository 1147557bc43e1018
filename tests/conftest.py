"""Test-suite settings: hypothesis draws the same examples on every run (derandomize), so a
property test that passes here passes in CI; `HYPOTHESIS_PROFILE=explore` searches afresh."""

import os

from hypothesis import HealthCheck, settings

settings.register_profile("deterministic", derandomize=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("explore", deadline=None, max_examples=500)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))
