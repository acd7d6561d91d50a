"""Shared test settings: Hypothesis runs derandomized under CI (same examples every run, so a CI
failure reproduces locally with ``CI=true``); locally it explores new examples each run. Neither has
a per-example deadline: the properties are about values, and a loaded machine makes Hypothesis's
200 ms default fail a correct example as "flaky"; its slow-data health check is off for the same reason."""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

_UNTIMED = {"deadline": None, "suppress_health_check": [HealthCheck.too_slow]}
settings.register_profile("ci", derandomize=True, print_blob=True, **_UNTIMED)
settings.register_profile("dev", **_UNTIMED)
settings.load_profile("ci" if os.environ.get("CI") else "dev")
