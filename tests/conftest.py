"""Shared test configuration.

Hypothesis explores new random examples on a developer's machine; under CI (``CI`` set) it runs a fixed,
derandomised set of examples so that a CI result can be reproduced and does not depend on the draw.
"""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
