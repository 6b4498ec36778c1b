import os

os.environ.setdefault("MPLBACKEND", "Agg")

from hypothesis import settings

import pvfc

pvfc.configure()  # float64, the compilation cache, XLA's threads (what the CLI does)

settings.register_profile("pvfc", max_examples=40, deadline=None, derandomize=True)
settings.load_profile("pvfc")
