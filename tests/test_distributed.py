"""Sweeps over several processes (jax.distributed on localhost) equal the one-process sweep."""

import json
import os
import socket
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

import wormjax
from wormjax._design import devices
from wormjax._design import sweep as S

KW = dict(response="transient", t_end=0.004, dt=1e-5, settle_time=0.001)
# fast: metrics without a time integration (compile in seconds), 5 points: a batch of 4 and
# one of 1 padded to the 2 devices
FAST_VALUES = {"mu": [0.02, 0.03, 0.045, 0.06, 0.075]}
FAST_METRICS = ("efficiency", "back_driving_efficiency")
# slow: time-integrated metrics and gradients, 6 points
VALUES = {"mu": [0.03, 0.05, 0.07], "k_g": [0.3e8, 0.4e8]}
METRICS = ("peak:y2", "rms:theta_gx", "efficiency")
GRAD = ("peak:y2", ("mu", "k_g"))

# argv: coordinator ("none": one process with two CPU devices), process id, output folder,
# what ("metrics" or "grad"), settings and values as JSON
WORKER = textwrap.dedent("""
    import json, sys
    import jax
    coordinator, process_id, out, what = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
    kw, values, metrics, (gmetric, wrt) = (json.loads(a) for a in sys.argv[5:9])
    if coordinator == "none":
        jax.config.update("jax_num_cpu_devices", 2)
    else:
        jax.config.update("jax_num_cpu_devices", 1)
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=2, process_id=process_id,
                                   initialization_timeout=60)
        assert jax.process_count() == 2 and len(jax.local_devices()) == 1
    assert len(jax.devices()) == 2
    import numpy as np, wormjax
    from wormjax._design import sweep as S
    p = wormjax.paper_preset()
    if what == "metrics":
        r = S.sweep(p, values, metrics=tuple(metrics), batch_size=4, **kw)
    else:
        r = S.sweep_gradients(p, values, gmetric, wrt=tuple(wrt), batch_size=4, **kw)
    r.save(out)
    arrays = {k: np.asarray(v).tolist() for k, v in r.metrics.items()}
    print("RESULT", json.dumps(arrays))
""")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _bits(x):
    return np.asarray(x, dtype=np.float64).view(np.int64)


def _launch(what, folders, values, metrics, *, coordinator=True, timeout=240):
    """Run WORKER in len(folders) processes (a coordinator on 127.0.0.1 when there are
    several); returns their stdout, after checking that every one succeeded."""
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("JAX_NUM_CPU_DEVICES", None)
    # the device count is the worker's own; XLA's other settings stay those of this process,
    # whose sweep the workers' must equal to the bit
    flags = [f for f in env.pop("XLA_FLAGS", "").split() if not f.startswith(devices.XLA_DEVICE_COUNT_FLAG)]
    if flags:
        env["XLA_FLAGS"] = " ".join(flags)
    address = f"127.0.0.1:{_free_port()}" if coordinator else "none"
    args = [what, json.dumps(KW), json.dumps(values), json.dumps(metrics), json.dumps(GRAD)]
    procs = [subprocess.Popen([sys.executable, "-c", WORKER, address, str(i), str(folder), *args], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i, folder in enumerate(folders)]
    results = []
    try:
        for p in procs:
            results.append((p.returncode, *p.communicate(timeout=timeout)))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for p, (_, out, err) in zip(procs, results):
        assert p.returncode == 0, out + err[-3000:]
    return [out for _, out, _ in results]


def _check_equal(folder, one, metrics):
    # distinct points give distinct values: the bitwise comparison can fail
    assert len(set(_bits(one.metrics[metrics[0]]).tolist())) == one.size
    with np.load(folder / "sweep.npz") as z:
        np.testing.assert_array_equal(z["points"], one.points)
        for m in metrics:
            np.testing.assert_array_equal(_bits(z[f"metric:{m}"]), _bits(one.metrics[m]), err_msg=m)


def _result(stdout):
    return json.loads(stdout.split("RESULT", 1)[1])


@pytest.fixture(scope="module")
def two_processes(tmp_path_factory):
    folders = [tmp_path_factory.mktemp(f"process{i}") / "out" for i in range(2)]
    return folders, _launch("metrics", folders, FAST_VALUES, FAST_METRICS)


def test_two_processes_equal_the_one_process_sweep_to_the_last_bit(two_processes):
    folders, stdout = two_processes
    one = S.sweep(wormjax.paper_preset(), FAST_VALUES, metrics=FAST_METRICS, shard=False, batch_size=4, **KW)
    _check_equal(folders[0], one, FAST_METRICS)
    for text in stdout:   # every process returns the whole result, not only its share
        got = _result(text)
        for m in FAST_METRICS:
            np.testing.assert_array_equal(_bits(got[m]), _bits(one.metrics[m]), err_msg=m)


def test_only_process_zero_writes(two_processes):
    folders, _ = two_processes
    assert sorted(os.listdir(folders[0])) == ["sweep.csv", "sweep.json", "sweep.npz"]
    assert not folders[1].exists()
    assert jax.process_count() == 1


@pytest.mark.slow
def test_time_integrated_metrics_over_two_processes_equal_one_process(tmp_path):
    folders = [tmp_path / "p0", tmp_path / "p1"]
    _launch("metrics", folders, VALUES, METRICS)
    one = S.sweep(wormjax.paper_preset(), VALUES, metrics=METRICS, shard=False, batch_size=4, **KW)
    _check_equal(folders[0], one, METRICS)


@pytest.mark.slow
def test_gradients_over_two_processes_equal_one_process_with_two_devices(tmp_path):
    """The per-device program of a two-process sweep is the one of a one-process sweep over
    two devices; its gradients are bit-identical to that run's. (Against an unsharded run
    they are not: a batch of 4 points on one device and of 2 on each of two compile to
    different programs, and d(peak:y2)/d(mu) differs between them by up to 2e-4 relative
    at these points, while the forward metrics agree to the bit.)"""
    folders = [tmp_path / "p0", tmp_path / "p1"]
    _launch("grad", folders, VALUES, METRICS)
    _launch("grad", [tmp_path / "one"], VALUES, METRICS, coordinator=False)
    with np.load(folders[0] / "sweep.npz") as a, np.load(tmp_path / "one" / "sweep.npz") as b:
        assert sorted(a.files) == sorted(b.files) and len(a.files) == 4
        for key in a.files:
            np.testing.assert_array_equal(_bits(a[key]), _bits(b[key]), err_msg=key)
        assert np.all(np.isfinite(a[f"grad:{GRAD[0]}:mu"])) and np.any(a[f"grad:{GRAD[0]}:mu"] != 0)
