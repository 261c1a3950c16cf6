"""STYLE.md §5's import rules, followed transitively through every ``crayon_jax`` module.

Every import counts, at module level or inside a function (a lazy import still runs). A module's
reach is all it imports, then all they import, and so on; each rule bounds a layer's reach.
Allowed exceptions are listed in ``EXCEPTIONS``, each with its reason; an exception must be a
leaf (its own reach stays inside ``FOUNDATION``), so it cannot smuggle a layer in.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "crayon_jax"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _imports(name: str, path: Path):
    """(imported module, names taken from it) for each import in the file."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, ()
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([node.module] if node.module else []))
            for a in node.names:
                full = f"{base}.{a.name}"
                # "from a.b import c": c is a module (a.b.c) or a name in a.b.
                yield (full, ()) if full in MODULES else (base, (a.name,))


GRAPH = {n: {m for m, _ in _imports(n, p) if m.startswith("crayon_jax")}
         for n, p in MODULES.items()}


def _with_parents(mod: str):
    """Importing a.b.c runs a/__init__, a/b/__init__ and a/b/c; a package ``__init__`` that
    imports only FOUNDATION (the lazy public names, ``names.lazy_exports``) adds nothing, so
    only those that import more are listed."""
    parts = mod.split(".")
    heads = [".".join(parts[:i]) for i in range(1, len(parts))]
    return ([h for h in heads if h in MODULES and any(not _under(g, FOUNDATION) for g in GRAPH[h])]
            + ([mod] if mod in MODULES else []))


def reach(name: str) -> set[str]:
    """Every crayon_jax module that importing ``name`` imports (not ``name`` itself)."""
    seen, stack = set(), [name]
    while stack:
        for d in GRAPH.get(stack.pop(), ()):
            for m in _with_parents(d):
                if m not in seen and m != name:
                    seen.add(m)
                    stack.append(m)
    return seen


def _under(mod: str, prefixes) -> bool:
    return any(mod == p or mod.startswith(p + ".") for p in prefixes)


# Modules everything may import: the cross-module pytrees and constants, the camera math, the
# jax/numpy-only jit-at-padded-sizes helper, and stdlib/numpy-only leaves (the one
# did-you-mean, the one atomic writer, config overrides).
FOUNDATION = ("crayon_jax.types", "crayon_jax.constants", "crayon_jax.geometry",
              "crayon_jax.padded", "crayon_jax.names", "crayon_jax.fileio",
              "crayon_jax.overrides")

# (layer, what its reach may contain besides FOUNDATION and itself), STYLE.md §5.
RULES = {
    "crayon_jax.sim": (),
    "crayon_jax.prompts": (),
    "crayon_jax.model": (),
    "crayon_jax.losses": (),
    "crayon_jax.assets": (),
    "crayon_jax.data": ("crayon_jax.sim", "crayon_jax.prompts"),
    "crayon_jax.train": ("crayon_jax.model", "crayon_jax.losses", "crayon_jax.data.loader"),
    "crayon_jax.eval": ("crayon_jax.sim", "crayon_jax.prompts", "crayon_jax.model",
                        "crayon_jax.losses"),
}

# (importer prefix, imported module or package) -> why the rule does not apply. A target in
# LEAF_OK is a leaf (test_exceptions_are_leaves) and is not followed; any other target is
# followed, and what it reaches must stay inside what the importer's layer may reach.
EXCEPTIONS = {
    ("crayon_jax.model", "crayon_jax.prompts.templates"):
        "the question/answer text format and its bins are the one text source of truth: the "
        "tokenizer, heads and decoder must read the numbers the data was written with",
    ("crayon_jax.losses", "crayon_jax.prompts.templates"):
        "L_T's bin centres are the answer format's bins (templates.bin_centers)",
    ("crayon_jax.train", "crayon_jax.prompts.templates"):
        "the training loop's answer scoring reads the answer format",
    ("crayon_jax.data.loader", "crayon_jax.data.shards"):
        "the shard schema (numpy only) is the data -> train seam",
    ("crayon_jax.data.loader", "crayon_jax.data.splits"):
        "the loader filters by split and holds out validation objects (numpy + json)",
    ("crayon_jax.data.loader", "crayon_jax.data.augment"):
        "augmentation runs inside the loader's batches (numpy, prompt noise and texts)",
    ("crayon_jax.data.augment", "crayon_jax.prompts.noise"):
        "prompt noise turns the drawn strokes (numpy)",
    ("crayon_jax.data.augment", "crayon_jax.prompts.text"):
        "augmented questions are re-rendered from the text templates",
    ("crayon_jax.data.loader", "crayon_jax.prompts.draw"):
        "the loader draws the crayons at the sampled level (opencv, no simulator)",
    ("crayon_jax.sim", "crayon_jax.convex"):
        "the hull budget repairs merged hulls with the one MJX-acceptance check",
    ("crayon_jax.assets", "crayon_jax.convex"):
        "the converter writes only hulls that pass the same MJX-acceptance check",
    ("crayon_jax.eval", "crayon_jax.data"):
        "eval trial sets are built from the data generator's scene jobs (same scenes, cameras "
        "and GT candidates; README 'Closed-loop evaluation'), and the harness and policies "
        "re-render their views with it; data reaches only sim/ and prompts/, which eval/ may "
        "reach anyway (the walk follows it and checks that)",
}

# Leaves reached by the exceptions may themselves import these (and FOUNDATION).
LEAF_OK = {
    "crayon_jax.prompts.templates": (),
    "crayon_jax.data.shards": (),
    "crayon_jax.data.splits": (),
    "crayon_jax.prompts.noise": ("crayon_jax.prompts.templates",),
    "crayon_jax.prompts.text": ("crayon_jax.prompts.templates",),
    "crayon_jax.prompts.draw": (),
    "crayon_jax.data.augment": ("crayon_jax.prompts.noise", "crayon_jax.prompts.templates",
                                "crayon_jax.prompts.text", "crayon_jax.prompts.draw"),
    "crayon_jax.convex": (),
}

# Imports of a library's private internals: each named, contained in one module.
PRIVATE_EXTERNAL = {
    ("crayon_jax.convex", "mujoco.mjx._src.mesh"):
        "MJX's own mesh preprocessing is the acceptance test for a hull (no public API)",
    ("crayon_jax.sim.mjx_patch", "mujoco.mjx._src"):
        "the hull-kernel patch (version-guarded there, tested in tests/sim/test_mjx_patch.py)",
}


def _exception(importer: str, imported: str) -> str | None:
    """The exception target (module or package) that allows this edge, or None."""
    return next((dst for src, dst in EXCEPTIONS
                 if _under(importer, (src,)) and _under(imported, (dst,))), None)


def violations(mod: str, layer: str) -> list[str]:
    """Import paths from ``mod`` that leave what ``layer`` may reach.

    Walks the import edges transitively; an edge into FOUNDATION, the layer or its allowed
    layers is followed; a named exception edge is accepted (followed unless its target is a
    leaf of ``LEAF_OK``); any other edge is a violation.
    """
    allowed = [*FOUNDATION, layer, *RULES[layer]]
    bad, seen, stack = [], {mod}, [(mod, mod)]
    while stack:
        u, path = stack.pop()
        for d in GRAPH.get(u, ()):
            for v in _with_parents(d):
                if v in seen:
                    continue
                seen.add(v)
                if _under(v, allowed):
                    stack.append((v, f"{path} -> {v}"))
                elif (dst := _exception(u, v)) is None:
                    bad.append(f"{path} -> {v}")
                elif v not in LEAF_OK:  # a package let in: it may use itself, nothing more
                    allowed.append(dst)
                    stack.append((v, f"{path} -> {v}"))
    return bad


@pytest.mark.parametrize("layer", sorted(RULES))
def test_layer_reach_follows_the_rule(layer):
    bad = [b for m in MODULES if _under(m, (layer,)) for b in violations(m, layer)]
    assert not bad, "\n".join(bad)


def test_the_walk_finds_a_transitive_violation(monkeypatch):
    """Self-check: train -> data.loader is allowed, but a loader that imported the generator
    would bring the simulator in two steps, and the walk must say so."""
    assert not violations("crayon_jax.train.loop", "crayon_jax.train")
    graph = {k: set(v) for k, v in GRAPH.items()}
    graph["crayon_jax.data.loader"].add("crayon_jax.data.generate")
    monkeypatch.setitem(globals(), "GRAPH", graph)
    bad = violations("crayon_jax.train.loop", "crayon_jax.train")
    assert any(b.endswith("crayon_jax.data.loader -> crayon_jax.data.generate") for b in bad), bad


def test_train_reaches_no_simulator_or_eval():
    """The data -> train seam: training imports no sim/ and no eval/ module at all."""
    for mod in (m for m in MODULES if _under(m, ("crayon_jax.train",))):
        hit = [d for d in reach(mod) if _under(d, ("crayon_jax.sim", "crayon_jax.eval",
                                                   "crayon_jax.data.generate"))]
        assert not hit, (mod, sorted(hit))


def test_exceptions_are_leaves():
    """What an exception lets in reaches only FOUNDATION and the leaves it is listed with."""
    for (_, dst), why in EXCEPTIONS.items():
        assert why and dst in MODULES, dst
    for mod, also in LEAF_OK.items():
        bad = [d for d in reach(mod) if not _under(d, (*FOUNDATION, *also))]
        assert not bad, (mod, sorted(bad))


def test_foundation_imports_only_foundation():
    for mod in FOUNDATION:
        assert not [d for d in reach(mod) if not _under(d, FOUNDATION) and d != "crayon_jax"], mod


# (importer, module) pairs whose private names the importer may use, with the reason.
PRIVATE_OK = {
    ("crayon_jax.model.vla", "crayon_jax.model.layers"):
        "vla reuses layers' init helper and mask constant (_normal, _NEG); model/ is the lead's "
        "and was being edited: make them public there",
}


def test_no_private_names_across_modules():
    """``from crayon_jax.x import _y`` and ``x._y`` on another crayon_jax module are private
    reach-ins: make the helper public where it is shared."""
    bad = []
    for name, path in MODULES.items():
        tree = ast.parse(path.read_text())
        aliases = {}
        for mod, names in _imports(name, path):
            if mod.startswith("crayon_jax") and mod != name:
                bad += [f"{name}: from {mod} import {n}" for n in names
                        if n.startswith("_") and not n.startswith("__")
                        and (name, mod) not in PRIVATE_OK]
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith(
                    "crayon_jax"):
                for a in node.names:
                    if f"{node.module}.{a.name}" in MODULES:
                        aliases[a.asname or a.name] = f"{node.module}.{a.name}"
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.startswith("crayon_jax") and a.asname:
                        aliases[a.asname] = a.name
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in aliases and aliases[node.value.id] != name
                    and node.attr.startswith("_") and not node.attr.startswith("__")
                    and (name, aliases[node.value.id]) not in PRIVATE_OK):
                bad.append(f"{name}: {node.value.id}.{node.attr}")
    assert not bad, "\n".join(sorted(set(bad)))


def test_private_library_internals_are_named():
    bad = []
    for name, path in MODULES.items():
        for mod, names in _imports(name, path):
            full = [mod, *(f"{mod}.{n}" for n in names)]
            if mod.startswith("crayon_jax") or "._" not in mod:
                continue
            if not any(name == src and _under(f, (dst,)) for src, dst in PRIVATE_EXTERNAL
                       for f in full[1:] or full):
                bad.append(f"{name} -> {full[-1]}")
    assert not bad, "\n".join(bad)


def test_mjx_private_fields_are_read_in_one_module():
    """``._impl`` (MJX's private Model/Data fields) is touched only by sim/mjx_patch.py, which
    version-guards it (``check_internals``); others call its accessors (``contacts``)."""
    bad = []
    for name, path in MODULES.items():
        if name == "crayon_jax.sim.mjx_patch":
            continue
        bad += [f"{name}:{n.lineno}" for n in ast.walk(ast.parse(path.read_text()))
                if isinstance(n, ast.Attribute) and n.attr == "_impl"]
    assert not bad, bad


def test_library_never_imports_experiments_or_tests():
    bad = [f"{n} -> {m}" for n, p in MODULES.items() for m, _ in _imports(n, p)
           if m.split(".")[0] in ("experiments", "tests", "benchmarks", "notebooks")]
    assert not bad, bad


# experiments modules tests may use freely (the CLI layer itself is what they test), and the
# other names tests may take from experiments modules; anything else a test imports from
# experiments/ is library code that belongs in crayon_jax/.
CLI_MODULES = ("experiments._cli", "experiments.cli")
CLI_NAMES = {
    "main": "a command's entry point",
    "_plot": "experiments.sweep's plot writer, tested for the file mode it writes (issue 19)",
}


def test_tests_import_library_code_from_the_library():
    """Tests reach experiments/ only through commands: ``main`` and the CLI layer."""
    bad = []
    for path in sorted((ROOT / "tests").rglob("*.py")):
        tree = ast.parse(path.read_text())
        aliases = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] \
                    == "experiments":
                for a in node.names:
                    full = f"{node.module}.{a.name}"
                    if (ROOT / (full.replace(".", "/") + ".py")).is_file():
                        aliases[a.asname or a.name] = full
                    elif node.module not in CLI_MODULES and a.name not in CLI_NAMES:
                        bad.append(f"{path.relative_to(ROOT)}: from {node.module} import {a.name}")
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in aliases and aliases[node.value.id] not in CLI_MODULES
                    and node.attr not in CLI_NAMES):
                bad.append(f"{path.relative_to(ROOT)}: {aliases[node.value.id]}.{node.attr}")
    assert not bad, "\n".join(sorted(set(bad)))
