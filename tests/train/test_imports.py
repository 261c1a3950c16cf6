"""STYLE.md §5 import rule for train/: model/, losses.py, data/loader (never sim/ or eval/)."""

import ast
from pathlib import Path

import crayon_jax.train

# prompts.templates is the one text source of truth that model/ and losses.py read as well;
# names.py (the one "did you mean" lookup) and fileio.py (the one atomic writer) are leaf
# modules (stdlib and numpy only).
ALLOWED = ("crayon_jax.model", "crayon_jax.losses", "crayon_jax.data.loader",
           "crayon_jax.train", "crayon_jax.types", "crayon_jax.geometry",
           "crayon_jax.constants", "crayon_jax.prompts.templates", "crayon_jax.names",
           "crayon_jax.fileio")


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            # "from a.b import c" -> "a.b.c" (c: a module or a name in a.b)
            yield from (f"{node.module}.{a.name}" for a in node.names)


def test_train_imports_only_what_the_rule_allows():
    files = sorted(Path(crayon_jax.train.__file__).parent.glob("*.py"))
    assert {f.name for f in files} >= {"step.py", "loop.py", "config.py"}
    bad = []
    for f in files:
        mods = [m for m in _imports(f) if m.startswith("crayon_jax")]
        bad += [(f.name, m) for m in mods
                if not any(m == a or m.startswith(a + ".") for a in ALLOWED)]
    assert not bad, bad
