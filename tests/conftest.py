"""Shared pytest configuration: Hypothesis draws the same examples on every CI run (``CI`` set),
so a CI result is reproducible; locally it keeps exploring new examples."""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
