"""The floors of docs/architecture.md, read from the source (``ast``, every import, also inside functions).

- the foundation (``nerfpose/*.py``, ``nerfpose.datasets``) imports no stage and not the wiring;
- a stage imports no wiring; the wiring (``nerfpose.app``) imports the stages at its top level;
- nothing imports a module by string (``importlib.import_module``);
- a module imports another stage's (or the wiring's) modules inside a function only where that module
  brings an optional heavy dependency (torch, open3d, pycolmap, ray) a lighter command must not load.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import tomllib

REPO = Path(__file__).resolve().parents[1]
FOUNDATION_PACKAGES = ("nerfpose", "nerfpose.datasets")
STAGES = ("nerfpose.capture", "nerfpose.labeling", "nerfpose.reconstruct", "nerfpose.regress", "nerfpose.bop_eval",
          "nerfpose.synth")
WIRING = "nerfpose.app"
HEAVY = ("torch", "torchvision", "open3d", "pycolmap", "ray")


def _modules() -> dict[str, Path]:
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())
    mods = {}
    for pkg, folder in cfg["tool"]["setuptools"]["package-dir"].items():
        for f in sorted((REPO / folder).glob("*.py")):
            mods[pkg if f.stem == "__init__" else f"{pkg}.{f.stem}"] = f
    return mods


MODULES = _modules()


def _package(mod: str) -> str:
    """The floor unit of a module: its stage, the wiring, or the foundation package it is in."""
    for p in (WIRING, *STAGES, "nerfpose.datasets"):
        if mod == p or mod.startswith(p + "."):
            return p
    return "nerfpose"


def _imports(mod: str) -> list[tuple[str, bool, int]]:
    """(imported nerfpose module, inside a function?, line) of module ``mod``; also ``import_module`` calls."""
    path = MODULES[mod]
    tree = ast.parse(path.read_text())
    out = []

    def visit(node, in_func):
        for ch in ast.iter_child_nodes(node):
            f = in_func or isinstance(ch, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            names = []
            if isinstance(ch, ast.Import):
                names = [a.name for a in ch.names]
            elif isinstance(ch, ast.ImportFrom):
                if ch.level:
                    base = mod.split(".") if path.stem == "__init__" else mod.split(".")[:-1]
                    base = base[: len(base) - (ch.level - 1)]
                    m = ".".join(base + ([ch.module] if ch.module else []))
                else:
                    m = ch.module or ""
                names = [f"{m}.{a.name}" if f"{m}.{a.name}" in MODULES else m for a in ch.names]
            elif isinstance(ch, ast.Call) and getattr(ch.func, "attr", getattr(ch.func, "id", None)) == "import_module":
                out.append(("import_module", f, ch.lineno))
            for n in names:
                while n and n not in MODULES and "." in n:
                    n = n.rsplit(".", 1)[0]
                if n in MODULES:
                    out.append((n, f, ch.lineno))
            visit(ch, f)

    visit(tree, False)
    return out


def _heavy(mod: str, seen: set[str] | None = None) -> bool:
    """Does importing ``mod`` load an optional heavy dependency (at its top level or its top-level imports')?"""
    seen = seen if seen is not None else set()
    if mod in seen:
        return False
    seen.add(mod)
    tree = ast.parse(MODULES[mod].read_text())
    for node in tree.body:
        if isinstance(node, ast.Import) and any(a.name.split(".")[0] in HEAVY for a in node.names):
            return True
        if isinstance(node, ast.ImportFrom) and not node.level and (node.module or "").split(".")[0] in HEAVY:
            return True
    return any(_heavy(n, seen) for n, f, _ in _imports(mod) if not f and n in MODULES)


EDGES = [(m, *e) for m in MODULES for e in _imports(m)]


def test_the_floors_hold():
    bad = []
    for src, dst, _in_func, line in EDGES:
        if dst == "import_module":
            bad.append(f"{src}:{line} imports a module by string")
            continue
        a, b = _package(src), _package(dst)
        if a in FOUNDATION_PACKAGES and (b in STAGES or b == WIRING):
            bad.append(f"{src}:{line} (foundation) imports {dst}")
        if a in STAGES and b == WIRING:
            bad.append(f"{src}:{line} (a stage) imports the wiring {dst}")
    assert not bad, "\n".join(bad)


def test_no_other_stage_imported_inside_a_function_unless_heavy():
    bad = [f"{src}:{line} imports {dst} inside a function" for src, dst, in_func, line in EDGES
           if in_func and dst != "import_module" and _package(src) != _package(dst)
           and _package(dst) in (*STAGES, WIRING) and not _heavy(dst)]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("mod", [m for m in MODULES if _package(m) == WIRING])
def test_the_wiring_imports_the_stages_at_the_top(mod):
    late = [f"{dst}:{line}" for src, dst, in_func, line in EDGES if src == mod and in_func
            and _package(dst) in STAGES and not _heavy(dst)]
    assert not late, late


def test_the_command_loads_no_heavy_dependency():
    """The wiring imports every stage at its top level; that must stay light (``nerfpose eval --help``
    loads no torch, open3d, pycolmap or Ray)."""
    import subprocess
    import sys

    code = ("import sys, nerfpose.app.cli; "
            f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"importing nerfpose.app.cli loaded {out}"
