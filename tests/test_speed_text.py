"""What the speed responses say, from made-up sweeps and branches (no computation): jumps
only where the up and down sweeps part by more than their scatter, folds only where there
are some, the unstable speed bands of the linear response named."""

import numpy as np

from wormjax._app.design_commands import fold_text, sweep_text
from wormjax._design.speed import SpeedResponse
from wormjax._periodic import continuation

GRID = np.linspace(700.0, 760.0, 13)


def test_sweeps_that_scatter_about_one_branch_have_no_jump():
    rng = np.random.default_rng(0)
    branch = 1.0 + 0.5 * (GRID - 700.0) / 60.0
    up = branch * (1 + 0.03 * rng.standard_normal(GRID.size))
    down = branch * (1 + 0.03 * rng.standard_normal(GRID.size))
    found = continuation.jumps(GRID, up, down)
    assert found["up"] is None and found["down"] is None and found["band"] == []
    assert 0.0 < found["scatter"] < 0.1
    text = sweep_text(dict(jump_up_rpm=None, hysteresis_band_rpm=[], sweep_scatter=found["scatter"]), 200, 13)
    assert "no jump" in text and "jump up" not in text


def test_sweeps_that_part_have_their_jumps_and_band():
    # up stays on the high branch to 740 rpm, down on the low one to 715 rpm
    high, low = np.full(GRID.size, 2.0), np.full(GRID.size, 1.0)
    up = np.where(GRID <= 740.0, high, low) * (1 + 0.01 * np.sin(GRID))
    down = np.where(GRID <= 715.0, high, low) * (1 + 0.01 * np.cos(GRID))
    found = continuation.jumps(GRID, up, down)
    assert found["up_interval"] == (740.0, 745.0) and found["down_interval"] == (715.0, 720.0)
    assert found["band"] == [float(v) for v in GRID if 715.0 < v <= 740.0]
    summary = dict(jump_up_rpm=found["up"], jump_down_rpm=found["down"], hysteresis_band_rpm=found["band"],
                   sweep_scatter=found["scatter"])
    assert "jump up at 742.5 rpm, down at 717.5 rpm; hysteresis band 720 to 740 rpm" in sweep_text(summary, 200, 13)


def test_a_band_wider_than_half_the_grid_is_not_taken_for_scatter():
    up = np.where(GRID <= 755.0, 2.0, 1.0)
    down = np.where(GRID <= 705.0, 2.0, 1.0)
    found = continuation.jumps(GRID, up, down)
    assert len(found["band"]) == 10 and found["up_interval"] == (755.0, 760.0)


def test_folds_only_where_there_are_some():
    assert fold_text([]) == "no fold on the branch"
    assert fold_text([dict(rpm=444.95), dict(rpm=480.0)]) == "folds at 444.95, 480 rpm"


def test_the_linear_response_names_its_unstable_bands():
    rpm = np.array([300.0, 400.0, 500.0, 600.0, 700.0, 800.0, 900.0])
    radius = np.array([0.99, 1.01, 1.02, 0.99, 1.1, 0.99, 1.05])
    r = SpeedResponse(rpm=rpm, peaks={}, max_mesh_force=rpm, static_mesh_force=1.0, dynamic_factor=rpm,
                      floquet_radius=radius, resonances=[], settings={})
    assert r.unstable_bands() == [(400.0, 500.0), (700.0, 700.0), (900.0, 900.0)]
    stable = SpeedResponse(rpm=rpm, peaks={}, max_mesh_force=rpm, static_mesh_force=1.0, dynamic_factor=rpm,
                           floquet_radius=np.full(7, 0.99), resonances=[], settings={})
    assert stable.unstable_bands() == []
