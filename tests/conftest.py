"""Hypothesis explores fresh examples on a developer's machine and a fixed sequence on CI (CI=true), so a
CI run can never fail on an example nobody has seen; a failure found locally is kept in .hypothesis/."""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
