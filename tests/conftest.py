"""Settings every test shares: deterministic property tests, one torch thread, quiet AGM warnings, a
cache of checked documents of its own.

Property-based tests (hypothesis) run derandomized, so that a run is reproducible and CI and a
developer see the same examples; set ``HYPOTHESIS_PROFILE=explore`` for fresh random examples.
Shared helpers (paths, the CLI runner, formula strategies, the brute-force reference evaluator)
are in ``tests/support``.
"""

from __future__ import annotations

import os
import tempfile

from hypothesis import settings

# checked documents cached by the tests (and the commands they start) stay out of the user's cache
os.environ.setdefault("STLC_CACHE_DIR", tempfile.mkdtemp(prefix="stlc-test-cache-"))

settings.register_profile("stlc", derandomize=True, deadline=None)
settings.register_profile("explore", deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "stlc"))


def pytest_configure(config) -> None:
    import torch

    torch.set_num_threads(1)  # the suite is many small problems: one thread is faster and steadier
