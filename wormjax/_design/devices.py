"""How many CPU devices JAX makes, chosen before its backend starts.

JAX's CPU backend is one device unless told otherwise, and one device runs one program at
a time: a sweep on a 2-core workstation then uses one core. :func:`use_cpu_devices` makes
the CPU backend expose ``n`` devices (by default one per core this process may run on), so
that :func:`wormjax._design.sweep.sweep` shards its batches over all of them. The ``wormjax``
command calls it before it computes anything (``--devices N`` to choose). It changes the
CPU backend only: on a machine with an accelerator JAX's default devices stay the
accelerator's.

It must run before JAX initialises its backend, that is before the first computation,
array creation or ``jax.devices()`` call of the process; importing ``jax`` or ``wormjax``
beforehand is fine. Afterwards the count is fixed for the life of the process, and
:func:`use_cpu_devices` raises a RuntimeError that says so (unless the count asked for is
the one already in use).

Example (at the top of a script; not run as a doctest, whose process has started JAX):
    >>> import wormjax
    >>> from wormjax._design.devices import use_cpu_devices
    >>> use_cpu_devices(1)   # doctest: +SKIP
    1
"""

from __future__ import annotations

import os
import re

import jax

XLA_DEVICE_COUNT_FLAG = "--xla_force_host_platform_device_count"
ENV_DEVICE_COUNT = "JAX_NUM_CPU_DEVICES"


def cpu_cores() -> int:
    """Number of CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def environment_cpu_devices() -> int | None:
    """The CPU device count the environment already asks for, or None: ``JAX_NUM_CPU_DEVICES``,
    else ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS``."""
    text = os.environ.get(ENV_DEVICE_COUNT, "").strip()
    if text:
        return _check_count(text, ENV_DEVICE_COUNT)
    match = re.search(re.escape(XLA_DEVICE_COUNT_FLAG) + r"=(\S+)", os.environ.get("XLA_FLAGS", ""))
    if match:
        return _check_count(match.group(1), f"XLA_FLAGS {XLA_DEVICE_COUNT_FLAG}")
    return None


def _check_count(n, what: str) -> int:
    if isinstance(n, str):
        try:
            n = int(n.strip())
        except ValueError:
            raise ValueError(f"{what} must be a whole number of devices >= 1, got {n!r}") from None
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"{what} must be a whole number of devices >= 1, got {n!r}")
    return n


IF_STARTED = ("raise", "keep")


def use_cpu_devices(n: int | None = None, *, if_started: str = "raise") -> int:
    """Make JAX's CPU backend expose ``n`` devices; returns the count in use.

    n: devices (an int >= 1); None takes the count the environment asks for
    (:func:`environment_cpu_devices`) and otherwise one device per core
    (:func:`cpu_cores`). More devices than cores is allowed (they share the cores).
    if_started: what to do when JAX's backend already runs with another count: "raise"
    (a RuntimeError saying when to call this) or "keep" (leave it, return its count).

    Must run before JAX initialises its backend (the first computation, array or
    ``jax.devices()`` call). Raises ValueError for a bad ``n`` or ``if_started``.

    Example:
        >>> from wormjax._design.devices import use_cpu_devices
        >>> use_cpu_devices()     # doctest: +SKIP
        2
    """
    if if_started not in IF_STARTED:
        raise ValueError(f"if_started must be one of {IF_STARTED}, got {if_started!r}")
    if n is None:
        n = environment_cpu_devices() or cpu_cores()
    n = _check_count(n, "the number of CPU devices")
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:
        current = len(jax.devices("cpu"))
        if current == n or if_started == "keep":
            return current
        raise RuntimeError(
            f"cannot make {n} CPU devices: JAX's backend is already running with {current}; call "
            f"wormjax._design.devices.use_cpu_devices({n}) before the first JAX computation, array or "
            f"jax.devices() call of the process (right after the imports), or set "
            f"{ENV_DEVICE_COUNT}={n} in the environment") from None
    return n
