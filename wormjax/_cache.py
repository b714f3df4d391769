"""JAX's persistent compilation cache: compiled programs kept on disk between processes.

A fresh Python process compiles every program it runs again (most of the wall time of a
short ``wormjax simulate``); with the cache on, a later process loads them from the folder.
The command line turns it on by default; a script does with :func:`use_compilation_cache`.
"""

from __future__ import annotations

import os
import tempfile

CACHE_ENV = "WORMJAX_CACHE_DIR"   # a folder; empty or "off" turns the cache off
OFF_WORDS = ("", "off")


def default_cache_dir() -> str:
    """The user's cache folder for wormjax's compiled programs: ``$XDG_CACHE_HOME/wormjax/jax``
    (``~/.cache/wormjax/jax`` where XDG_CACHE_HOME is not set)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "wormjax", "jax")


def cache_dir_from_environment() -> str | None:
    """The folder ``WORMJAX_CACHE_DIR`` names, :func:`default_cache_dir` where it is not set,
    None where it is empty or ``off``."""
    value = os.environ.get(CACHE_ENV)
    if value is None:
        return default_cache_dir()
    return None if value.strip().lower() in OFF_WORDS else os.path.expanduser(value)


def _writable(path: str) -> None:
    """Create ``path`` and prove it writable with a probe file (raises OSError)."""
    os.makedirs(path, exist_ok=True)
    fd, probe = tempfile.mkstemp(dir=path, prefix=".probe-")
    os.close(fd)
    os.remove(probe)


def use_compilation_cache(path: str | os.PathLike | None = None, *, enable: bool = True) -> str | None:
    """Keep the programs JAX compiles in ``path``, so that a later process loads them
    instead of compiling again (JAX's persistent compilation cache, small programs included).

    Args:
        path: the folder (created if missing); None: :func:`default_cache_dir`.
        enable: False turns the cache off for the rest of the process.

    Returns:
        The folder in use, or None (turned off).

    Raises:
        OSError: the folder cannot be created or written (the cache is then left off).

    Example:
        A script calls ``wormjax.use_compilation_cache()`` once, before its first run, to keep
        its programs in the user's cache folder (what the command line does by default):

        >>> import tempfile, wormjax
        >>> folder = tempfile.TemporaryDirectory()
        >>> wormjax.use_compilation_cache(folder.name) is not None
        True
        >>> wormjax.use_compilation_cache(enable=False) is None   # off again
        True
        >>> folder.cleanup()
    """
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    def off():
        jax.config.update("jax_compilation_cache_dir", None)
        compilation_cache.reset_cache()

    if not enable:
        off()
        return None
    folder = os.path.abspath(os.fspath(default_cache_dir() if path is None else path))
    try:
        _writable(folder)
    except OSError:
        off()
        raise
    jax.config.update("jax_compilation_cache_dir", folder)
    # the programs of a short run compile in well under JAX's 1 s threshold: keep them all
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    compilation_cache.reset_cache()   # the next compilation reads the folder set now
    return folder
