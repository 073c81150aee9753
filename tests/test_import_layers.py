"""The package's layers only look down (docs/DESIGN.md, "Layers").

Every module of bench/ is parsed (imports inside functions included: a deferred import is still a
dependency). A module may import its own group and any group of a lower layer; a group of the same
layer or of a higher one is a violation, and so is any cycle between modules."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "bench"

# bottom to top; each layer a tuple of groups (module prefixes). Groups of one layer are peers:
# neither imports the other.
LAYERS: tuple[tuple[str, ...], ...] = (
    (
        "bench",
        "bench.host_allocator",
        "bench.particle_types",
        "bench.atomic",
        "bench.compile_cache",
        "bench.overflow",
        "bench.paper_numbers",
        "bench.progress",
    ),
    ("bench.sph", "bench.models", "bench.scene_file"),
    ("bench.scenes",),
    ("bench.data", "bench.scene_setup"),
    ("bench.geometry", "bench.frame_kinematics"),
    ("bench.metrics", "bench.relax"),
    ("bench.case", "bench.generate", "bench.validation"),
    ("bench.horizon",),
    ("bench.evaluate",),
    ("bench.rollout_folder", "bench.render"),
    ("bench.animate", "bench.export_vtk"),
    ("bench.train",),
    ("bench.results",),
    ("bench.harness",),
    ("bench.stability", "bench.reports", "bench.export_mlflow"),
    ("bench.cli",),
)


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def package_modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The package's modules that `name` imports anywhere in its text."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            targets = [prefix] + [f"{prefix}.{a.name}" for a in node.names]
        else:
            continue
        found.update(t for t in targets if t in modules and t != name)
    return found


def group_of(module: str) -> tuple[int, str]:
    """(layer index, group) of a module: the group whose prefix matches it longest."""
    best: tuple[int, str] | None = None
    for i, layer in enumerate(LAYERS):
        for g in layer:
            # the root package's group is its __init__ alone
            inside = module == g or (g != "bench" and module.startswith(g + "."))
            if inside and (best is None or len(g) > len(best[1])):
                best = (i, g)
    if best is None:
        raise AssertionError(f"{module} belongs to no layer: add it to LAYERS here and to docs/DESIGN.md")
    return best


def graph() -> dict[str, set[str]]:
    modules = package_modules()
    return {m: imports_of(m, p, modules) for m, p in modules.items()}


def upward_imports(edges: dict[str, set[str]]) -> list[str]:
    bad = []
    for m, targets in sorted(edges.items()):
        lm, gm = group_of(m)
        for t in sorted(targets):
            lt, gt = group_of(t)
            if gt == gm or lt < lm:
                continue
            # a package's __init__ is below its own modules
            if m == gm and t.startswith(gm + "."):
                continue
            where = "a peer" if lt == lm else "a layer above"
            bad.append(f"{m} imports {t} ({where}: {gm} -> {gt})")
    return bad


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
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
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_every_module_has_a_layer():
    for m in package_modules():
        group_of(m)


def test_no_import_cycle():
    found = cycles(graph())
    assert not found, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in found)


def test_imports_only_look_down():
    bad = upward_imports(graph())
    assert not bad, f"{len(bad)} imports against the layers (docs/DESIGN.md):\n" + "\n".join(bad)


@pytest.mark.parametrize(
    "edges, expect_cycle, expect_upward",
    [
        ({"bench.sph.kernel": {"bench.scenes"}, "bench.scenes": set()}, False, True),
        ({"bench.scenes": {"bench.sph.kernel"}, "bench.sph.kernel": set()}, False, False),
        ({"bench.metrics.a": {"bench.relax"}, "bench.relax": set()}, False, True),  # peers
        ({"bench.case.a": {"bench.case.b"}, "bench.case.b": {"bench.case.a"}}, True, False),
    ],
)
def test_the_checks_catch_hand_made_violations(edges, expect_cycle, expect_upward):
    assert bool(cycles(edges)) is expect_cycle
    assert bool(upward_imports(edges)) is expect_upward
