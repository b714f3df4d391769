"""Every example in the docstrings of the wormjax package runs and prints what it says.

The modules are found by walking the package, so a new module's examples are run without
listing it here. The examples that compile a long run are marked slow.
"""

import doctest
import importlib
import pkgutil

import pytest

import wormjax

# Examples that take more than about 3 s each (a run, a gradient or a tuning loop to compile).
SLOW = {
    "wormjax._design.metrics.peak_amplitude",
    "wormjax._model.modal.modes",
    "wormjax._integrate.newmark.integrate",
    "wormjax._response.steady_state.floquet_radius",
    "wormjax._response.simulation.simulate",
    "wormjax._response.steady_state.steady_state",
    "wormjax._design.speed",
    "wormjax._design.sweep",
    "wormjax._design.metrics.metrics",
    "wormjax._design.tune.tune",
    "wormjax._design.sensitivity",
    "wormjax._design.sensitivity.global_sensitivity",
    "wormjax._design.calibrate.calibrate",
    "wormjax._periodic.continuation",
    "wormjax._periodic.period",
    "wormjax._periodic.orbit",
    "wormjax._integrate.blocks",
    "wormjax._model.assembly.assemble",
    "wormjax._integrate.response.combine_stats",
    "wormjax._integrate.step",
}


def _examples():
    finder = doctest.DocTestFinder()
    found = []
    for info in pkgutil.walk_packages(wormjax.__path__, prefix="wormjax."):
        module = importlib.import_module(info.name)
        for test in finder.find(module, info.name):
            if test.examples:
                found.append(test)
    return sorted(found, key=lambda t: t.name)


EXAMPLES = _examples()


def test_the_package_has_examples():
    parts = {part for t in EXAMPLES for part in t.name.split(".")}
    assert {"config", "assembly", "newmark", "stability", "system"} <= parts


@pytest.mark.parametrize(
    "test", [pytest.param(t, id=t.name, marks=[pytest.mark.slow] if t.name in SLOW else [])
             for t in EXAMPLES])
def test_docstring_example(test):
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    report = []
    result = runner.run(test, out=report.append, clear_globs=True)
    assert result.failed == 0, "".join(report)
