"""The dependency direction of the three packages and of md's layers, read from the source.

Every ``import`` and ``from ... import`` of every module under kramers/, langevin/ and md/ is
collected with ``ast`` (function-local and conditional imports included) and mapped to a layer
by the table below, which says which layers each layer may import: kramers imports neither
langevin nor md; langevin never imports md; md's library (core, file formats, engine, analysis,
side physics) never imports md's jobs or its command line, and the analysis runs no MD.

Known violations are listed in ``ALLOWED``, one line each with the reason, until the modules
move. The test fails on any violation not listed, and on a listed one that no longer occurs (so
the list shrinks as the layout is fixed, and never hides a new one).

Within the packages of ``CHECKED``: no import cycle (through any import, function-local ones
included), and no function-local import of our own modules except those of ``DEFERRED``, the
one list of imports a command puts off until it runs, for start-up time.
"""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("powdershear", "kramers", "langevin", "md")

# ---- the layer map: layer, its module prefixes, the other layers it may import --------------------
# A module belongs to the layer of its longest matching prefix (a prefix matches the module itself
# and its submodules), so the bare "md" prefix catches every md module not named elsewhere.
LAYERS = [
    ("infrastructure", ("powdershear",), ()),
    ("toolkit command line", ("powdershear.__main__",),
     ("infrastructure", "kramers", "langevin", "md core", "md command line")),
    ("kramers", ("kramers",), ("infrastructure",)),
    ("langevin", ("langevin",), ("infrastructure", "kramers")),
    ("md core", ("md", "md.scene", "md.core"), ("infrastructure", "kramers")),
    ("md formats", ("md.formats",), ("infrastructure", "kramers", "md core")),
    ("md engine", ("md.engine",), ("infrastructure", "kramers", "md core", "md formats")),
    ("md analysis", ("md.analysis",), ("infrastructure", "kramers", "langevin", "md core")),  # compute classes only
    ("md physics", ("md.physics",), ("infrastructure", "kramers", "md core")),
    ("md jobs", ("md.jobs",),
     ("infrastructure", "kramers", "langevin", "md core", "md formats", "md engine", "md analysis",
      "md physics")),
    ("md command line", ("md.__main__", "md.cli"),
     ("infrastructure", "kramers", "langevin", "md core", "md formats", "md engine", "md analysis",
      "md physics", "md jobs")),
]

# ---- known violations: (importer, imported) -> why it is still there ------------------------------
ALLOWED: dict[tuple[str, str], str] = {}

# ---- cycles and function-local imports --------------------------------------------------------------
#: the packages checked for import cycles and function-local imports of our own modules
CHECKED = ("powdershear", "kramers", "langevin", "md")
#: the function-local imports of our own modules that are allowed: importer -> (the module prefixes
#: it may import inside a function, why). Each is a command that imports the job behind it only
#: when it runs, so that ``--help`` and the other commands start without loading it.
DEFERRED: dict[str, tuple[tuple[str, ...], str]] = {
    "powdershear.__main__": (("kramers", "langevin", "md"), "only the package asked for is loaded"),
    "kramers.cli": (("kramers.fem", "kramers.bench"), "solve, bench: scikit-fem and matplotlib "
                    "(kramers.cli.DEFERRED_IMPORTS)"),
    "md.cli.analysis": (("md.physics", "md.analysis", "md.jobs.patterns", "md.formats"),
                        "restitution, fcc-energy, analyze, patterns, survey: numba, scipy, matplotlib"),
    "md.cli.io": (("md.formats", "md.engine"), "export-lammps: the engine and the readers (numba)"),
    "md.cli.report": (("md.jobs.report", "md.jobs.joint_refit"),
                      "report and joint: the whole chain (MD, analysis, FEM, Langevin), the FEM fits"),
    "md.cli.run": (("md.engine", "md.jobs.bench"), "run, bench: the engine (numba)"),
    "md.cli.sweep": (("md.jobs.sweep", "md.jobs.phase_diagram"),
                     "sweep: the engine, the classifier, matplotlib"),
}


def _layer(module: str) -> str:
    best = None
    for name, prefixes, _ in LAYERS:
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and (best is None or len(p) > best[0]):
                best = (len(p), name)
    assert best is not None, module
    return best[1]


_MAY_IMPORT = {name: set(may) | {name} for name, _, may in LAYERS}


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _imports(module: str, path: Path, known: dict, local_only: bool = False) -> set[str]:
    """Project modules imported anywhere in the file (``from a import b`` counts as a.b when
    a.b is a module, else as a); with ``local_only`` those imported inside a function."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    found = set()
    nodes = ast.walk(tree)
    if local_only:
        nodes = (n for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
                 for n in ast.walk(f))
    for node in nodes:
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod
                     for a in node.names]
        else:
            continue
        for n in names:
            if n.split(".")[0] not in PACKAGES:
                continue
            while n not in known and "." in n:  # import a.b.c where c is an attribute
                n = n.rsplit(".", 1)[0]
            found.add(n)
    return found


def _violations() -> set[tuple[str, str]]:
    known = _modules()
    bad = set()
    for module, path in known.items():
        mine = _layer(module)
        for target in _imports(module, path, known):
            if _layer(target) not in _MAY_IMPORT[mine]:
                bad.add((module, target))
    return bad


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph.get(v, ()):
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _checked(module: str) -> bool:
    return module.split(".")[0] in CHECKED


def _import_graph(known: dict) -> dict[str, set[str]]:
    return {m: {t for t in _imports(m, p, known) if _checked(t) and t != m}
            for m, p in known.items() if _checked(m)}


def _undeclared_local_imports(known: dict) -> tuple[list[str], list[str]]:
    """(function-local imports of our modules not in DEFERRED, DEFERRED prefixes never used)."""
    bad, used = [], set()
    for m, p in sorted(known.items()):
        if not _checked(m):
            continue
        prefixes = DEFERRED.get(m, ((), ""))[0]
        for t in sorted(_imports(m, p, known, local_only=True)):
            hit = [q for q in prefixes if t == q or t.startswith(q + ".")]
            if hit:
                used.update((m, q) for q in hit)
            else:
                bad.append(f"{m} imports {t} inside a function (move it to the top, or declare it "
                           "in DEFERRED)")
    unused = [f"DEFERRED entry no longer used, remove it: {m} -> {q}"
              for m, (qs, _) in DEFERRED.items() for q in qs if (m, q) not in used]
    return bad, unused


def test_no_import_cycles():
    cycles = _cycles(_import_graph(_modules()))
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_no_undeclared_function_local_imports():
    bad, unused = _undeclared_local_imports(_modules())
    assert not bad and not unused, "\n".join(bad + unused)


def test_the_checks_see_a_planted_cycle_and_a_planted_local_import(tmp_path):
    # two modules that import each other, one of them inside a function: both checks fire
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("from md.fake_b import x\n")
    b.write_text("def f():\n    from md.fake_a import y\n    return y\n")
    known = {"md.fake_a": a, "md.fake_b": b}
    assert _cycles(_import_graph(known)) == [["md.fake_a", "md.fake_b"]]
    bad, _ = _undeclared_local_imports(known)
    assert bad == ["md.fake_b imports md.fake_a inside a function (move it to the top, or declare it "
                   "in DEFERRED)"]
    assert _cycles({"x": {"y"}, "y": set()}) == []


def test_the_layer_map_covers_every_module():
    mods = _modules()
    assert "md.engine" in mods and "powdershear" in mods and "langevin._kernels" in mods
    for m in mods:
        _layer(m)  # raises for a module outside the map
    # every prefix of the map names a real module or package (no rotten entries)
    for name, prefixes, may in LAYERS:
        for p in prefixes:
            assert p in mods, (name, p)
        assert set(may) <= set(_MAY_IMPORT), (name, may)


def test_no_import_points_up():
    found = _violations()
    new = sorted(found - set(ALLOWED))
    gone = sorted(set(ALLOWED) - found)
    msg = "\n".join([f"{a} ({_layer(a)}) imports {b} ({_layer(b)})" for a, b in new]
                    + [f"ALLOWED entry no longer occurs, remove it: {e}" for e in gone])
    assert not new and not gone, msg


def test_the_walker_sees_function_local_and_relative_imports(tmp_path):
    # the walker itself: a local import in a function and a relative import are both found
    src = "def f():\n    from md.jobs.report import x\n\nfrom . import engine\nimport powdershear as c\n"
    p = tmp_path / "mod.py"
    p.write_text(src)
    known = {"md.jobs.report": p, "md.engine": p, "powdershear": p, "md": p}
    assert _imports("md.fake", p, known) == {"md.jobs.report", "md.engine", "powdershear"}


@pytest.mark.parametrize("path", sorted((ROOT / "tests").glob("test_*.py")), ids=lambda p: p.name)
def test_no_importorskip_of_the_project(path):
    # an ImportError of our own modules is a failure, never a skip
    own = re.compile(r"importorskip\(\s*['\"](kramers|langevin|md)(\.|['\"])")
    assert not own.search(path.read_text()), path.name


#: kramers.fem in the order of the method: each module may import only those before it
FEM_ORDER = ("mesh", "domain", "locate", "linear", "options", "solution", "estimate", "setup",
             "adaptive", "affine")


def test_kramers_fem_modules_follow_the_method():
    import ast
    import pathlib

    import kramers.fem

    root = pathlib.Path(kramers.fem.__file__).parent
    found = {p.stem for p in root.glob("*.py")} - {"__init__"}
    assert found == set(FEM_ORDER), f"kramers/fem holds {sorted(found)}; add new modules to FEM_ORDER"
    for i, name in enumerate(FEM_ORDER):
        tree = ast.parse((root / f"{name}.py").read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("kramers.fem."):
                dep = node.module.split(".")[2]
                assert dep in FEM_ORDER[:i], f"kramers.fem.{name} imports kramers.fem.{dep}, which comes later"
