"""The code of the docs site runs: every ```python block of every page under docs/, each
page's blocks in order in one namespace, as a reader would run them; and every ```toml
block is a configuration the command line accepts, with the values it says.

An HTML comment on the line before a block says how it is tested:

- ``<!-- test: slow -->``: only in the slow tier (a gradient or a tuning loop to compile);
- ``<!-- test: fresh process -->`` (before a page's first block): the page runs in a new
  Python process, for what must come before JAX starts (``use_cpu_devices``);
- ``<!-- test: fresh process, slow -->``: both;
- ``<!-- test: not run, REASON -->``: never here; the reason names what does run it.
"""

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from wormjax._app import config_reader

DOCS = Path(__file__).resolve().parent.parent / "docs"
FENCE = re.compile(r"^```(\S*)[^\n]*\n(.*?)^```[ \t]*$", re.M | re.S)
MARKER = re.compile(r"<!--\s*test:\s*(.*?)\s*-->\s*\Z")
KINDS = ("slow", "fresh process", "fresh process, slow")


def blocks(page: Path, language: str = "python") -> list[tuple[str, str]]:
    """The page's blocks of ``language`` as (marker, code), marker "" where none precedes it."""
    text = page.read_text()
    found = []
    for fence in FENCE.finditer(text):
        if fence.group(1) != language:
            continue
        before = text[:fence.start()].rstrip("\n").rsplit("\n", 1)[-1]
        marker = MARKER.search(before)
        found.append((marker.group(1) if marker else "", fence.group(2)))
    return found


PAGES = sorted(p for p in DOCS.rglob("*.md") if blocks(p))


def runnable(page: Path, *, slow: bool) -> list[str]:
    return [code for marker, code in blocks(page)
            if not marker.startswith("not run") and (slow or not marker.endswith("slow"))]


def run_page(page: Path, codes: list[str], folder: Path, monkeypatch) -> None:
    if blocks(page)[0][0].startswith("fresh process"):
        script = folder / "page.py"
        script.write_text("\n".join(codes))
        done = subprocess.run([sys.executable, str(script)], cwd=folder, capture_output=True,
                              text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-4000:]
        return
    monkeypatch.chdir(folder)
    namespace = {"__name__": "__guide__"}
    for i, code in enumerate(codes):
        exec(compile(code, f"{page.relative_to(DOCS)}, block {i + 1}", "exec"), namespace)


def test_the_markers_are_known_and_placed():
    for page in PAGES:
        text = page.read_text()
        for comment in re.finditer(r"<!--\s*test:\s*(.*?)\s*-->", text):
            kind = comment.group(1)
            assert kind in KINDS or (kind.startswith("not run, ") and len(kind) > 12), (
                f"{page.name}: unknown test marker {kind!r}")
            after = text[comment.end():].lstrip(" \t")
            assert after.startswith("\n```python"), f"{page.name}: {kind!r} precedes no python block"
        later = [marker for marker, _ in blocks(page)[1:]]
        assert not any(m.startswith("fresh process") for m in later), (
            f"{page.name}: 'fresh process' marks the first block only")


def test_every_guide_page_runs_code_in_one_tier_or_the_other():
    guide = sorted((DOCS / "guide").glob("*.md")) + [DOCS / "getting-started.md"]
    for page in guide:
        assert runnable(page, slow=True), f"{page.name} has no python block that runs"


@pytest.mark.large_compile
@pytest.mark.parametrize("page", [p for p in PAGES if runnable(p, slow=False)],
                         ids=lambda p: str(p.relative_to(DOCS)))
def test_page(page, tmp_path, monkeypatch):
    run_page(page, runnable(page, slow=False), tmp_path, monkeypatch)


@pytest.mark.slow
@pytest.mark.parametrize("page", [p for p in PAGES if runnable(p, slow=True) != runnable(p, slow=False)],
                         ids=lambda p: str(p.relative_to(DOCS)))
def test_whole_page(page, tmp_path, monkeypatch):
    run_page(page, runnable(page, slow=True), tmp_path, monkeypatch)


TOML_BLOCKS = [(page, code) for page in sorted(DOCS.rglob("*.md")) for _, code in blocks(page, "toml")]


def test_the_docs_show_a_configuration():
    assert TOML_BLOCKS


@pytest.mark.parametrize("page, code", TOML_BLOCKS, ids=lambda x: getattr(x, "name", "toml"))
def test_configuration_block(page, code):
    table = tomllib.loads(code)
    config = config_reader.from_dict(table, source=page.name)
    assert (config.preset, config.wheel) == (table.get("preset", "paper"), table.get("wheel", "bronze"))
    for field, value in table.get("params", {}).items():
        assert float(getattr(config.params, field)) == value, field
    for key, value in table.get("simulation", {}).items():
        assert getattr(config.simulation, key) == value, key
    if "sweep" in table:
        assert config.sweep.mode == table["sweep"].get("mode", "grid")
        assert dict(config.sweep.values) == {k: tuple(v) for k, v in table["sweep"]["values"].items()}
        assert config.sweep.metrics == tuple(table["sweep"].get("metrics", config.sweep.metrics))
