"""Settings of the whole test session.

- No compiled programs are kept on disk unless WORMJAX_CACHE_DIR names a folder (the
  command line's default is the user's cache folder).
- A test process that holds more than ``RSS_LIMIT_MB`` after a test file empties JAX's
  in-memory caches: it keeps the compiled programs later files share (the presets', say)
  until they would add up past the limit.
"""

import gc
import os

import pytest

os.environ.setdefault("WORMJAX_CACHE_DIR", "off")

RSS_LIMIT_MB = 900


def _rss_mb() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


@pytest.fixture(autouse=True, scope="module")
def _bounded_compiled_programs():
    yield
    if os.path.exists("/proc/self/status") and _rss_mb() > RSS_LIMIT_MB:
        import jax

        jax.clear_caches()
        gc.collect()
