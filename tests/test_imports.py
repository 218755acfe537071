"""How the packages import: the light entry points load no heavy dependency, and no module imports
itself back through another (an import cycle makes a module's names depend on who imported first)."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"swabsim": ROOT / "backend" / "swabsim", "swabsim_viewer": ROOT / "frontend" / "swabsim_viewer"}

#: what the command line, `import swabsim` and the REST client must not load (each costs 0.5-5 s)
HEAVY = ("numba", "fastapi", "sqlalchemy", "distributed", "matplotlib", "trimesh", "fcl", "scipy.optimize")


def _loaded_after(code: str) -> list[str]:
    """The HEAVY modules a fresh interpreter has loaded after running ``code``."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.splitlines()[-1])


@pytest.mark.parametrize(
    "code",
    [
        "import swabsim",
        "import swabsim.client",
        "from swabsim.cli import build_parser; build_parser()",  # every command and flag, from the kind table
        "from swabsim.studies import kinds; kinds.describe()",
    ],
)
def test_light_entry_points_load_no_heavy_dependency(code):
    assert _loaded_after(code) == []


def test_the_command_line_answers_help_without_the_engine():
    out = subprocess.run(
        [sys.executable, "-m", "swabsim", "simulate", "--help"], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0 and "--force" in out.stdout


def _module_name(path: Path, pkg: str, root: Path) -> str:
    parts = [pkg, *path.relative_to(root).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _import_graph() -> dict[str, set[str]]:
    """module -> the package modules it imports anywhere in its body (functions included, not under
    ``if TYPE_CHECKING``); an import of a package's own ancestors is left out (Python runs those first)."""
    files = {
        _module_name(p, pkg, root): p for pkg, root in PACKAGES.items() for p in sorted(root.rglob("*.py"))
    }
    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        deps: set[str] = set()

        def visit(node, mod=mod, is_pkg=is_pkg, deps=deps):
            for ch in ast.iter_child_nodes(node):
                if isinstance(ch, ast.If) and "TYPE_CHECKING" in ast.unparse(ch.test):
                    continue
                if isinstance(ch, ast.Import):
                    targets = [a.name for a in ch.names]
                elif isinstance(ch, ast.ImportFrom):
                    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    if ch.level:
                        base = base[: len(base) - ch.level + 1]
                        src = ".".join(base + ([ch.module] if ch.module else []))
                    else:
                        src = ch.module or ""
                    # from X import a: the module X.a if there is one, else X
                    targets = [f"{src}.{a.name}" if f"{src}.{a.name}" in files else src for a in ch.names]
                else:
                    visit(ch)
                    continue
                for t in targets:
                    while t and t not in files:
                        t = t.rpartition(".")[0]
                    if t and t != mod and not mod.startswith(t + "."):
                        deps.add(t)

        visit(ast.parse(path.read_text()))
        graph[mod] = deps
    return graph


def test_no_import_cycles():
    graph = _import_graph()
    cycles = []
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def walk(m):
        state[m] = 1
        path.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycles.append(path[path.index(d) :] + [d])
            elif d not in state:
                walk(d)
        path.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            walk(m)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)
