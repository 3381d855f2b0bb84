"""Acceptance of issue 18: no two modules of the package import each other (lazy imports
inside functions included), so each module's job can be read, tested and replaced alone."""

from __future__ import annotations

import ast
from pathlib import Path

import animepipe

ROOT = Path(animepipe.__file__).parent


def _modules() -> dict[str, Path]:
    out = {}
    for p in ROOT.rglob("*.py"):
        parts = ("animepipe", *p.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(path: Path, known: set[str]) -> set[str]:
    """The package modules a file imports anywhere in it (``from pkg import submodule`` counts as
    the submodule, not the package)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            subs = {f"{node.module}.{a.name}" for a in node.names} & known
            out |= subs
            if len(subs) < len(node.names):
                out.add(node.module)
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return out & known


def test_no_two_modules_import_each_other():
    mods = _modules()
    known = set(mods)
    deps = {name: _imports(path, known) - {name} for name, path in mods.items()}
    loops = sorted({tuple(sorted((a, b))) for a in deps for b in deps[a] if a in deps.get(b, ())})
    assert not loops, "modules importing each other: " + "; ".join(f"{a} <-> {b}" for a, b in loops)


def test_the_check_sees_a_loop(tmp_path):
    (tmp_path / "a.py").write_text("def f():\n    from animepipe.b import g\n")
    known = {"animepipe.a", "animepipe.b"}
    assert _imports(tmp_path / "a.py", known) == {"animepipe.b"}
