"""CPU device count: set before JAX starts, refused clearly afterwards; the command's --devices."""

import os
import subprocess
import sys
import textwrap

import jax
import pytest

from wormjax._app import cli
from wormjax._app import common
from wormjax._design import devices as D

# End-to-end and sweep cases: each compiles its own programs; run with -m slow.
pytestmark = pytest.mark.slow


def _python(code, **env):
    full = dict(os.environ, JAX_PLATFORMS="cpu")
    for key in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES"):
        full.pop(key, None)
    full.update(env)
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=full, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout.split()


def test_before_the_backend_starts_it_sets_the_count_and_afterwards_refuses_another():
    got = _python("""
        import jax, wormjax
        from wormjax import use_cpu_devices
        print(use_cpu_devices(3), len(jax.devices()), use_cpu_devices(3))
        try:
            use_cpu_devices(2)
        except RuntimeError as err:
            print("refused" if "already running with 3" in str(err) and "before the first" in str(err) else err)
        print(use_cpu_devices(2, if_started="keep"))
    """)
    assert got == ["3", "3", "3", "refused", "3"]


@pytest.mark.parametrize("env, expected", [
    ({}, D.cpu_cores()),
    ({"JAX_NUM_CPU_DEVICES": "3"}, 3),
    ({"XLA_FLAGS": "--xla_force_host_platform_device_count=4"}, 4),
])
def test_default_is_the_environment_choice_else_one_device_per_core(env, expected):
    got = _python("""
        import jax
        from wormjax import use_cpu_devices
        print(use_cpu_devices(), len(jax.devices()))
    """, **env)
    assert got == [str(expected), str(expected)]


@pytest.mark.parametrize("bad", [0, -2, 2.5, True, "two"])
def test_bad_counts_raise_naming_the_value(bad):
    with pytest.raises(ValueError, match=f"CPU devices must be .* got {bad!r}"):
        D.use_cpu_devices(bad)


def test_bad_if_started_raises_naming_the_value():
    with pytest.raises(ValueError, match="if_started .* got 'ignore'"):
        D.use_cpu_devices(2, if_started="ignore")


def test_bad_environment_count_names_the_variable(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=zero")
    monkeypatch.delenv("JAX_NUM_CPU_DEVICES", raising=False)
    with pytest.raises(ValueError, match="xla_force_host_platform_device_count.*'zero'"):
        D.environment_cpu_devices()


def test_command_uses_every_core_by_default():
    got = _python("""
        import jax
        from wormjax._app import cli
        assert cli.main(["check"]) == 0
        print("DEVICES", len(jax.devices()))
    """)
    assert got[-2:] == ["DEVICES", str(D.cpu_cores())]
    got = _python("""
        import jax
        from wormjax._app import cli
        assert cli.main(["check", "--devices", "3"]) == 0
        print("DEVICES", len(jax.devices()))
    """)
    assert got[-2:] == ["DEVICES", "3"]


def test_command_refuses_a_bad_or_late_device_count(capsys):
    assert cli.main(["check", "--devices", "0"]) == common.EXIT_USAGE
    assert "--devices" in capsys.readouterr().err
    n = len(jax.devices()) + 1     # this process's backend is running: another count is too late
    assert cli.main(["check", "--devices", str(n)]) == common.EXIT_USAGE
    err = capsys.readouterr().err
    assert "--devices" in err and "already running" in err
    assert cli.main(["check"]) == 0   # no flag: keeps the running backend's devices
