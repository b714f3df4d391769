"""Settings of the whole test session.

- The session keeps the programs it compiles in one compilation cache folder of its own,
  made empty at the start and removed at the end (``WORMJAX_CACHE_DIR``, unless that is set
  already). The test processes of pytest-xdist share it, so a program one of them compiled
  is loaded by the other, and by a file that runs after JAX's in-memory caches were emptied.
  A test that turns the cache off or moves it (test_cache, the command line's
  ``--no-cache``) has it turned on again in that folder after it.
- After a test whose process grew by more than ``TRIM_STEP_MB``, the process hands the memory
  it freed back to the system (glibc's ``malloc_trim``): XLA's compiler frees hundreds of MB
  after each large program, which the C allocator otherwise keeps.
- After a test file, a test process that holds more than ``RSS_LIMIT_MB`` of memory or more
  than a quarter of Linux's ``vm.max_map_count`` memory maps empties JAX's in-memory caches.
  Every compiled program JAX keeps holds its own memory maps (about 750 for an operating
  state); a process that reaches the limit dies in XLA's compiler (docs/internals.md, "The
  XLA compiler crash"). Below the limits it keeps the programs later files share; above
  them, a later file loads them from the session's cache folder.
- The tests marked ``large_compile`` (programs of several seconds and hundreds of MB) all run
  in one pytest-xdist process, one after another (``--dist loadgroup``), each with JAX's
  caches emptied first where the process holds more than ``LEAN_MB``, so that two such
  compilations never run at once and each starts beside few held programs.
- pytest-xdist's controller, which runs no test, never imports wormjax (nor JAX).
- The default tier (``-m 'not slow'``, pyproject's addopts) has XLA's LLVM back end optimise
  less (``DEFAULT_TIER_XLA_FLAG`` in ``XLA_FLAGS``, unless ``XLA_FLAGS`` sets the level
  already): its tests compile many programs and run each briefly, so they spend most of
  their time in the compiler. The slow tier, which CI runs too, compiles as users do.
"""

import ctypes
import ctypes.util
import gc
import os
import shutil
import tempfile

import pytest

RSS_LIMIT_MB = 600
LEAN_MB = 650
TRIM_STEP_MB = 100
# wormjax._cache.CACHE_ENV, named here so that pytest-xdist's controller, which runs no test,
# never imports wormjax and JAX (and holds their memory); the fixture below checks that it is.
CACHE_ENV = "WORMJAX_CACHE_DIR"

DEFAULT_TIER_XLA_FLAG = "--xla_backend_optimization_level=0"

if CACHE_ENV not in os.environ:   # the first process of the session: the others inherit it
    os.environ[CACHE_ENV] = _SESSION_CACHE = tempfile.mkdtemp(prefix="wormjax-test-programs-")
else:
    _SESSION_CACHE = None


def pytest_configure(config):
    # before pytest-xdist starts its test processes (they inherit it) and before JAX starts
    flags = os.environ.get("XLA_FLAGS", "")
    if (config.getoption("markexpr") == "not slow" and not hasattr(config, "workerinput")
            and "xla_backend_optimization_level" not in flags):
        os.environ["XLA_FLAGS"] = f"{flags} {DEFAULT_TIER_XLA_FLAG}".strip()


def pytest_collection_modifyitems(config, items):
    # one pytest-xdist process runs them all, one after another (--dist loadgroup)
    for item in items:
        if item.get_closest_marker("large_compile") is not None:
            item.add_marker(pytest.mark.xdist_group("large_compile"))


def pytest_unconfigure(config):
    if _SESSION_CACHE is not None and not hasattr(config, "workerinput"):
        shutil.rmtree(_SESSION_CACHE, ignore_errors=True)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """A large_compile test starts with JAX's caches emptied where its process holds more than
    LEAN_MB: its compilation's memory comes on top of what the process holds."""
    if (item.get_closest_marker("large_compile") is not None and os.path.exists("/proc/self/status")
            and _rss_mb() > LEAN_MB):
        _empty_caches()
    yield


def _rss_mb() -> float:
    with open("/proc/self/status") as status:
        return next((int(line.split()[1]) / 1024 for line in status if line.startswith("VmRSS:")), 0.0)


def _maps() -> int:
    with open("/proc/self/maps") as maps:
        return sum(1 for _ in maps)


def _map_limit() -> int:
    with open("/proc/sys/vm/max_map_count") as limit:
        return int(limit.read())


def _malloc_trim():
    """The C allocator's malloc_trim, or None where the C library has none (not glibc)."""
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name).malloc_trim if name else None
    except (OSError, AttributeError):
        return None


_TRIM = _malloc_trim() if os.path.exists("/proc/self/status") else None
_TRIMMED_AT = [0.0]   # the process's memory after its last trim (MB)


def _trim() -> None:
    if _TRIM is not None:
        _TRIM(0)
        _TRIMMED_AT[0] = _rss_mb()


@pytest.fixture(scope="session")
def _session_programs():
    """The session's compilation cache folder (None: WORMJAX_CACHE_DIR=off, no cache)."""
    from wormjax import _cache

    assert _cache.CACHE_ENV == CACHE_ENV
    return _cache.cache_dir_from_environment()


@pytest.fixture(autouse=True)
def _session_compilation_cache(_session_programs):
    import jax

    import wormjax

    if _session_programs is not None and jax.config.jax_compilation_cache_dir != os.path.abspath(_session_programs):
        wormjax.use_compilation_cache(_session_programs)
    yield


@pytest.fixture(autouse=True)
def _freed_memory_returned():
    yield
    if _TRIM is not None and _rss_mb() > _TRIMMED_AT[0] + TRIM_STEP_MB:
        _trim()


@pytest.fixture(autouse=True, scope="module")
def _bounded_compiled_programs():
    yield
    if os.path.exists("/proc/self/status") and (_rss_mb() > RSS_LIMIT_MB or _maps() > _map_limit() // 4):
        _empty_caches()


def _empty_caches() -> None:
    import jax

    jax.clear_caches()
    gc.collect()
    _trim()
