"""Robust tuning: the statistic of the smooth peak over samples of uncertain parameters."""

import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import numpy_reference
import wormjax
from wormjax._design import tune

SPP = 200   # the operating states of test_public_api: their programs are shared
UNCERTAIN = {"mu": (0.05, 0.08), "k_w": (0.9e8, 1.1e8)}
START = dict(k_g=4e7)   # the cast-iron drive, stable over the whole friction range


def start():
    return wormjax.preset("paper", wheel="cast_iron").replace(**START)


@pytest.mark.parametrize("statistic,expected", [
    ("mean", lambda y: np.mean(y)),
    ("mean_std", lambda y: np.mean(y) + 1.5 * np.std(y)),
    ("quantile", lambda y: np.quantile(y, 0.8)),
])
def test_statistics_against_numpy(statistic, expected):
    y = np.random.default_rng(0).lognormal(size=11)
    objective = wormjax.RobustObjective(UNCERTAIN, statistic=statistic, k=1.5, quantile=0.8)
    assert float(objective.reduce(jnp.asarray(y))) == pytest.approx(expected(y), rel=1e-12)


def test_samples_are_a_seeded_latin_hypercube():
    objective = wormjax.RobustObjective(UNCERTAIN, samples=8, seed=3)
    x = objective.points()
    assert x.shape == (8, 2)
    for j, (low, high) in enumerate(UNCERTAIN.values()):
        strata = np.floor((x[:, j] - low) / (high - low) * 8).astype(int)
        assert sorted(strata) == list(range(8))   # one sample in each eighth of the range
    np.testing.assert_array_equal(x, wormjax.RobustObjective(UNCERTAIN, samples=8, seed=3).points())
    assert not np.array_equal(x, wormjax.RobustObjective(UNCERTAIN, samples=8, seed=4).points())


def test_an_objective_is_one_setting_of_the_compiled_loss_only_with_its_ranges_in_order():
    same = wormjax.RobustObjective({"mu": [0.05, 0.08], "k_w": [0.9e8, 1.1e8]})
    swapped = wormjax.RobustObjective(dict(reversed(list(UNCERTAIN.items()))))
    assert same == wormjax.RobustObjective(UNCERTAIN) and hash(same) == hash(wormjax.RobustObjective(UNCERTAIN))
    assert swapped != wormjax.RobustObjective(UNCERTAIN)   # its samples' columns are the other way round


@pytest.mark.parametrize("objective,parameters,message", [
    (dict(statistic="max"), ["k_g"], "statistic must be one of"),
    (dict(quantile=1.0), ["k_g"], "quantile must be in (0, 1), got quantile = 1.0"),
    (dict(k=-1.0), ["k_g"], "k must be a finite number >= 0, got k = -1.0"),
    (dict(samples=1), ["k_g"], "samples = 1"),
    (dict(), ["k_w"], "objective: k_w is both tuned and uncertain"),
    (dict(uncertain={"mu": (0.08, 0.05)}), ["k_g"], "range of 'mu' = (0.08, 0.05)"),
])
def test_bad_objective_is_refused_naming_it(objective, parameters, message):
    settings = dict(uncertain=UNCERTAIN) | objective
    with pytest.raises(ValueError, match=re.escape(message)):
        wormjax.tune(start(), parameters, iterations=1, objective=wormjax.RobustObjective(**settings))


@pytest.fixture(scope="module")
def robust_run():
    objective = wormjax.RobustObjective(UNCERTAIN, statistic="mean_std", k=2.0, samples=3)
    return objective, wormjax.tune(start(), ["k_g"], iterations=1, steps_per_period=SPP, objective=objective)


# A sample of the friction range lets the normal load cross zero: steady_state says so.
# Slow: the robust loss and its gradient are one of the longest programs to compile (the
# default tier runs tune through test_public_api, and the objective's parts above).
@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:the normal mesh load falls")
def test_robust_tune_minimises_the_statistic_of_separately_computed_peaks(robust_run):
    objective, result = robust_run
    peaks, radii = [], []
    for point in objective.points():   # each sample's operating state, one at a time
        state = wormjax.steady_state(start().replace(**dict(zip(UNCERTAIN, map(float, point)))),
                                     steps_per_period=SPP)
        peaks.append(numpy_reference.power_mean(state.channel("theta_gy"), 100.0))
        radii.append(state.floquet.radius)   # numpy's eigenvalues
    statistic = np.mean(peaks) + 2.0 * np.std(peaks)
    first = result.path[0]
    assert first["peak"] == pytest.approx(statistic, rel=1e-9)
    assert first["floquet_radius"] == pytest.approx(np.max(radii), rel=1e-6)
    assert first["loss"] == pytest.approx(math.log(statistic), rel=1e-9)   # every sample inside the margin
    assert result.path[1]["k_g"] != first["k_g"] and result.best["feasible"]
    assert result.settings["objective"]["statistic"] == "mean_std"


@pytest.mark.slow
def test_robust_loss_gradient_against_finite_differences():
    p = start()
    objective = wormjax.RobustObjective({"mu": (0.05, 0.08)}, statistic="quantile", quantile=0.7, samples=5)
    lo, hi = jnp.array([0.35e8, 0.35e8]), jnp.array([1.5e8, 1.5e8])   # tune.MATERIAL_BOUNDS
    run = dict(response="steady", formulation="consistent", contact="linear", gamma=0.5, beta=0.25,
               adjoint=wormjax.CheckpointAdjoint(), steps_per_period=SPP)
    loss = tune.tuning_loss(p, ["k_w", "k_g"], lo, hi, channel="theta_gy", objective=objective, run=run,
                            steps=SPP, margin=2e-4, penalty_weight=10.0, sharpness=100.0)
    value = jax.jit(lambda z: loss(z)[0])
    z = tune.to_unbounded(jnp.array([float(p.k_w), float(p.k_g)]), lo, hi)
    grad = np.asarray(jax.jit(jax.grad(lambda z: loss(z)[0]))(z))
    h = 1e-4
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        fd = (float(value(z + e)) - float(value(z - e))) / (2 * h)
        assert grad[i] == pytest.approx(fd, rel=1e-4, abs=1e-8), i


def test_tune_table_reads_the_robust_keys_and_refuses_bad_ones():
    from wormjax._app import config, config_reader

    table = {"channel": "theta_gy", "parameters": ["k_g"], "uncertain": {"mu": [0.05, 0.08]},
             "statistic": "quantile", "quantile": 0.8, "samples": 8}
    cfg = config_reader.from_dict({"tune": table})
    assert cfg.tune.uncertain == (("mu", (0.05, 0.08)),) and cfg.tune.quantile == 0.8
    assert config_reader.from_dict(config.resolve(cfg)) == cfg
    for bad, message in (({"uncertain": {"k_g": [1e7, 2e7]}}, "[tune.uncertain] k_g = "),
                         ({"samples": 4}, "[tune] samples = 4: applies to robust tuning"),
                         ({"uncertain": {"mu": [0.05, 0.08]}, "quantile": 1.5}, "[tune] quantile = 1.5")):
        with pytest.raises(config.ConfigError, match=re.escape(message)):
            config_reader.from_dict({"tune": {"channel": "theta_gy", "parameters": ["k_g"], **bad}})
