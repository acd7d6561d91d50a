"""Shared test settings: Hypothesis runs derandomized under CI (same examples every run, so a CI
failure reproduces locally with ``CI=true``); locally it explores new examples each run."""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("dev")
settings.load_profile("ci" if os.environ.get("CI") else "dev")
