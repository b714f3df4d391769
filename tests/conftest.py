"""Settings of the whole test session.

- No compiled programs are kept on disk unless WORMJAX_CACHE_DIR names a folder (the
  command line's default is the user's cache folder).
- The default tier (``-m 'not slow'``) runs small sizes, where XLA's compilation is most of
  the time: its programs are compiled with the CPU backend's optimisation level 0 (the same
  operations and the same floating-point semantics, about half the compile time, slower
  code). The slow tier, the studies and the benchmarks compile as a user's programs do.
  ``WORMJAX_TEST_XLA_FLAGS`` overrides the flags of the default tier.
"""

import os

os.environ.setdefault("WORMJAX_CACHE_DIR", "off")

DEFAULT_TIER_XLA_FLAGS = "--xla_backend_optimization_level=0"


def pytest_configure(config):
    # Before any test module imports JAX: XLA reads its flags when the CPU backend starts.
    if "not slow" in (config.getoption("markexpr") or ""):
        flags = os.environ.get("WORMJAX_TEST_XLA_FLAGS", DEFAULT_TIER_XLA_FLAGS)
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {flags}".strip()
