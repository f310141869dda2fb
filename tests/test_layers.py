"""The layers of crest (docs/architecture.md): no import circles among the stages, the
schemas and the kind registry; the core never imports what is built on it.

The import graph is read from the source with :mod:`ast` (every ``import`` statement,
function-level ones included, relative ones resolved), not from what a run happens to
import.  Importing ``a.b.c`` runs ``a.b`` first, so an edge to a module is also an edge
to the packages above it (``crest`` itself left out).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
#: packages among whose modules no import circle is allowed
ACYCLIC = ("crest.pipeline", "crest.schemas", "crest.kinds")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted((SRC / "crest").rglob("*.py"))}


def _resolve(module: str, is_package: bool, level: int, name: str | None) -> str:
    """The absolute name of ``from <level dots><name> import ...`` written in ``module``."""
    if level == 0:
        return name or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def _with_parents(target: str, known, importer: str) -> set[str]:
    """``target`` (or the nearest module above it that exists) and the packages above it
    that do not contain ``importer``."""
    parts = target.split(".")
    while parts and ".".join(parts) not in known:
        parts.pop()  # e.g. crest.schemas.load_config -> crest.schemas
    out = set()
    for i in range(2, len(parts) + 1):  # crest.x, crest.x.y, ...: never the top-level crest
        name = ".".join(parts[:i])
        if i == len(parts) or not importer.startswith(name + "."):
            out.add(name)
    return out


def import_graph() -> dict[str, set[str]]:
    """``{module: {crest modules it imports}}`` over every module under src/crest."""
    mods = _modules()
    graph: dict[str, set[str]] = {}
    for mod, path in mods.items():
        is_pkg = path.name == "__init__.py"
        edges: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(mod, is_pkg, node.level, node.module)
                targets = [base] + [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in mods]
            for t in targets:
                if t == "crest" or t.startswith("crest."):
                    edges |= _with_parents(t, mods, mod)
        edges.discard(mod)
        graph[mod] = edges
    return graph


def _cycles(graph: dict[str, set[str]], within) -> list[list[str]]:
    """The import circles among the modules ``within`` selects (one path per circle found)."""
    nodes = {m for m in graph if within(m)}
    sub = {m: {t for t in graph[m] if t in nodes} for m in nodes}
    found, state, stack = [], {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for t in sorted(sub[m]):
            if state.get(t) == "open":
                found.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = "done"

    for m in sorted(nodes):
        if m not in state:
            visit(m)
    return found


def _in(*packages):
    return lambda m: any(m == p or m.startswith(p + ".") for p in packages)


def _imports_of(graph, sources, forbidden) -> list[str]:
    return sorted(f"{m} -> {t}" for m in graph if _in(*sources)(m) for t in graph[m] if _in(*forbidden)(t))


def test_graph_sees_function_level_and_relative_imports():
    """The walker itself: known edges of today's tree, a function-level one among them."""
    g = import_graph()
    assert "crest.kinds" in g["crest.pipeline.estimate"]  # from ..kinds import get_kind
    assert "crest.pipeline.estimate_rod" in g["crest.kinds.rod_image"]  # inside a function
    assert "crest.schemas._config_base" in g["crest.schemas._tendon_config"]  # from ._config_base import ...


def test_cycle_finder_finds_a_circle():
    graph = {"crest.pipeline.a": {"crest.pipeline.b"}, "crest.pipeline.b": {"crest.pipeline.a"}, "crest.pipeline.c": set()}
    assert _cycles(graph, _in("crest.pipeline")) == [["crest.pipeline.a", "crest.pipeline.b", "crest.pipeline.a"]]


def test_no_import_circles_among_stages_schemas_and_kinds():
    cycles = _cycles(import_graph(), _in(*ACYCLIC))
    assert not cycles, "import circles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_core_imports_no_stage_cli_engine_or_kind():
    bad = _imports_of(import_graph(), ("crest.mechanics", "crest.vision", "crest.estimation"), ("crest.pipeline", "crest.cli", "crest.engine", "crest.kinds"))
    assert not bad, "\n".join(bad)


def test_report_does_not_import_the_pipeline():
    bad = _imports_of(import_graph(), ("crest.report",), ("crest.pipeline",))
    assert not bad, "\n".join(bad)


def test_the_pipeline_and_the_core_do_not_import_the_benches():
    """The virtual benches and crest reproduce use the stages, never the reverse (issue 16)."""
    bad = _imports_of(import_graph(), ("crest.pipeline", "crest.engine", "crest.kinds", "crest.mechanics", "crest.vision", "crest.estimation", "crest.schemas"), ("crest.benches",))
    assert not bad, "\n".join(bad)


def test_kinds_use_the_estimators_public_names_only():
    """A kind names its fitter by crest.estimation's public API, never its private modules."""
    bad = [f"{m} -> {t}" for m, ts in import_graph().items() if _in("crest.kinds")(m) for t in ts if t.startswith("crest.estimation._")]
    assert not bad, "\n".join(bad)


def test_every_kind_has_its_config_parser():
    """The kinds crest lists (crest.kinds) are the kinds crest.toml may name (crest.schemas)."""
    from crest.kinds import KINDS
    from crest.schemas._config import KIND_PARSERS

    assert list(KINDS) == list(KIND_PARSERS)
    assert all(k.parse_config is KIND_PARSERS[name] for name, k in KINDS.items())


def test_unknown_kind_is_a_clear_input_error():
    from crest.kinds import get_kind
    from crest.schemas import CrestInputError

    with pytest.raises(CrestInputError, match="unknown robot kind 'ctr'.*rod-image, tendon-tracker, pcr"):
        get_kind("ctr")


def test_a_kind_without_an_estimator_or_simulator_is_refused_by_the_registry(tmp_path):
    """The kind-agnostic stages ask the registry; pcr has neither step (it calibrates E)."""
    from crest.pipeline.estimate import estimate
    from crest.pipeline.simulate import simulate
    from crest.schemas import CrestInputError

    (tmp_path / "crest.toml").write_text('contract = 1\n[dataset]\nkind = "pcr"\n')
    with pytest.raises(CrestInputError, match="crest estimate needs kind rod-image or tendon-tracker, got 'pcr'"):
        estimate(tmp_path)
    with pytest.raises(CrestInputError, match="simulate supports kind rod-image or tendon-tracker, got 'pcr'"):
        simulate(tmp_path / "loads.csv", tmp_path / "crest.toml", tmp_path / "out")
