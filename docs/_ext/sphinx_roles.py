"""A Griffe extension for the docs site: the docstrings' Sphinx roles as Markdown.

wormjax's docstrings name objects as ``:func:`wormjax.simulate``` (what Python's help and
doctest show as written). mkdocstrings reads Markdown, so each role becomes a link where it
names a public object (one in ``wormjax.__all__``) and inline code otherwise.
"""

import ast
import re
from pathlib import Path

import griffe

ROLE = re.compile(r":(?:func|class|data|mod|meth|attr|obj|exc):`~?([^`]+)`")
INIT = Path(__file__).resolve().parents[2] / "wormjax" / "__init__.py"


def public_names() -> frozenset[str]:
    """The names listed in ``wormjax.__all__``, read from the source without importing JAX."""
    for node in ast.parse(INIT.read_text()).body:
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            return frozenset(ast.literal_eval(node.value))
    raise ValueError(f"{INIT}: no __all__")


class SphinxRoles(griffe.Extension):
    """Rewrites the roles of every docstring before mkdocstrings parses it."""

    def __init__(self) -> None:
        self.public = public_names()

    def markdown(self, match: re.Match) -> str:
        target = match.group(1)
        name = target.removeprefix("wormjax.")
        if name in self.public:
            return f"[`{target}`][wormjax.{name}]"
        return f"`{target}`"

    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = ROLE.sub(self.markdown, obj.docstring.value)
