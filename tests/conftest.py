"""Settings of the whole test session.

- No compiled programs are kept on disk unless WORMJAX_CACHE_DIR names a folder (the
  command line's default is the user's cache folder).
- After a test file, a test process that holds more than ``RSS_LIMIT_MB`` of memory or more
  than a quarter of Linux's ``vm.max_map_count`` memory maps empties JAX's in-memory caches.
  Every compiled program JAX keeps holds its own memory maps (about 750 for an operating
  state); a process that reaches the limit dies in XLA's compiler (docs/internals.md, "The
  XLA compiler crash"). Below the limits it keeps the programs later files share.
"""

import gc
import os

import pytest

os.environ.setdefault("WORMJAX_CACHE_DIR", "off")

RSS_LIMIT_MB = 900


def _rss_mb() -> float:
    with open("/proc/self/status") as status:
        return next((int(line.split()[1]) / 1024 for line in status if line.startswith("VmRSS:")), 0.0)


def _maps() -> int:
    with open("/proc/self/maps") as maps:
        return sum(1 for _ in maps)


def _map_limit() -> int:
    with open("/proc/sys/vm/max_map_count") as limit:
        return int(limit.read())


@pytest.fixture(autouse=True, scope="module")
def _bounded_compiled_programs():
    yield
    if os.path.exists("/proc/self/status") and (_rss_mb() > RSS_LIMIT_MB or _maps() > _map_limit() // 4):
        import jax

        jax.clear_caches()
        gc.collect()
