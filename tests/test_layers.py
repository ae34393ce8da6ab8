"""The dependency direction of the three packages and of md's layers, read from the source.

Every ``import`` and ``from ... import`` of every module under kramers/, langevin/ and md/ is
collected with ``ast`` (function-local and conditional imports included) and mapped to a layer
by the table below, which says which layers each layer may import: kramers imports neither
langevin nor md; langevin never imports md; md's library (core, file formats, engine, analysis,
side physics) never imports md's jobs or its command line, and the analysis runs no MD.

Known violations are listed in ``ALLOWED``, one line each with the reason, until the modules
move. The test fails on any violation not listed, and on a listed one that no longer occurs (so
the list shrinks as the layout is fixed, and never hides a new one).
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


def _imports(module: str, path: Path, known: dict) -> set[str]:
    """Project modules imported anywhere in the file (``from a import b`` counts as a.b when
    a.b is a module, else as a)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    found = set()
    for node in ast.walk(tree):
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
