import os

os.environ.setdefault("MPLBACKEND", "Agg")

from hypothesis import settings

import pvfc  # noqa: F401  (float64 on)

settings.register_profile("pvfc", max_examples=40, deadline=None, derandomize=True)
settings.load_profile("pvfc")
