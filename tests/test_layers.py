"""Import rules between the top-level packages: the allowed graph, written once (MAY_IMPORT), as README's layout table has it.

Every .py file of each package is parsed with `ast`; an import of a first-party top-level package counts
wherever it stands (module level, inside a function, under TYPE_CHECKING), and so does
importlib.import_module("literal"). tests/ and bench/ may import anything and are not checked.
"""

from __future__ import annotations

import ast
import re
from collections import defaultdict
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# What each top-level package may import of ours (directly). Lower layers first; README's layout table
# has the same "may import" column (test below), each package's docstring says it in words.
MAY_IMPORT: dict[str, frozenset[str]] = {
    "bus": frozenset(),  # the contract: depends on nothing of ours
    "rigconfig": frozenset({"bus"}),  # the configuration is below every service
    "rigmodel": frozenset({"rigconfig"}),  # the machine's model: no bus, no simulator (DESIGN.md)
    "daq": frozenset({"bus", "rigconfig", "rigmodel"}),
    "sim_rig": frozenset({"bus", "rigconfig", "rigmodel", "daq"}),  # daq: its runs written as recordings
    "monitor": frozenset({"bus", "rigconfig", "rigmodel", "daq"}),  # daq: frames from recordings (replay)
    "relevitate": frozenset({"bus", "rigconfig", "rigmodel", "daq", "monitor"}),
    "dashboards": frozenset({"bus", "rigconfig", "rigmodel", "daq", "monitor", "relevitate"}),
    "ambguard": frozenset({"bus", "rigconfig", "rigmodel", "daq", "sim_rig", "monitor", "relevitate", "dashboards"}),
    "tools": frozenset({"bus", "rigconfig", "rigmodel", "daq", "sim_rig", "monitor", "relevitate", "dashboards"}),
}
FIRST_PARTY = frozenset(MAY_IMPORT)

def imported_packages(source: str, filename: str = "<src>") -> dict[str, list[int]]:
    """First-party top-level packages a module imports, each with the lines that import it (pure)."""
    found: dict[str, list[int]] = defaultdict(list)
    for node in ast.walk(ast.parse(source, filename)):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and ((isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
                   or (isinstance(node.func, ast.Name) and node.func.id in ("import_module", "__import__")))):
            names = [node.args[0].value]
        for name in names:
            top = name.split(".")[0]
            if top in FIRST_PARTY:
                found[top].append(node.lineno)
    return dict(found)


def scan() -> dict[str, dict[str, list[str]]]:
    """{package: {imported package: ["file:line", ...]}} over every package's .py files (self-imports left out)."""
    graph: dict[str, dict[str, list[str]]] = {}
    for pkg in sorted(FIRST_PARTY):
        edges: dict[str, list[str]] = defaultdict(list)
        for path in sorted((REPO / pkg).rglob("*.py")):
            rel = path.relative_to(REPO).as_posix()
            for top, lines in imported_packages(path.read_text(encoding="utf-8"), rel).items():
                if top != pkg:
                    edges[top] += [f"{rel}:{n}" for n in lines]
        graph[pkg] = dict(edges)
    return graph


@pytest.fixture(scope="module")
def actual() -> dict[str, dict[str, list[str]]]:
    return scan()


@pytest.fixture(scope="module")
def ruled(actual) -> dict[str, set[str]]:
    return {p: set(edges) for p, edges in actual.items()}


def reach(graph, start: str) -> set[str]:
    """Every package `start` imports, directly or through others."""
    seen, todo = set(), [start]
    while todo:
        for q in graph.get(todo.pop(), ()):
            if q not in seen:
                seen.add(q)
                todo.append(q)
    return seen


def cycles(graph) -> list[str]:
    return [p for p in graph if p in reach(graph, p)]


def test_the_scanner_sees_imports_in_functions_from_imports_and_import_module_calls():
    src = ("import os\nimport bus.codec as c\nfrom rigmodel.fe import build_rotor\nfrom . import sibling\n"
           "def f():\n    import sim_rig\n    return importlib.import_module('monitor.core')\n"
           "if TYPE_CHECKING:\n    from daq import node\nbusy = 'rigconfig'\n")
    assert imported_packages(src) == {"bus": [2], "rigmodel": [3], "sim_rig": [6], "monitor": [7], "daq": [9]}


def test_the_allowed_graph_itself_keeps_the_rules():
    assert MAY_IMPORT["bus"] == set()
    assert MAY_IMPORT["rigconfig"] <= {"bus"}
    assert MAY_IMPORT["rigmodel"] <= {"bus", "rigconfig"}
    assert not cycles(MAY_IMPORT)
    assert all("ambguard" not in allowed for allowed in MAY_IMPORT.values())
    assert all("tools" not in allowed for allowed in MAY_IMPORT.values())  # tools are not shipped
    for pkg in ("monitor", "relevitate", "dashboards"):
        assert "sim_rig" not in reach(MAY_IMPORT, pkg), pkg


def test_every_top_level_package_has_a_row_in_the_table():
    packages = {p.parent.name for p in REPO.glob("*/__init__.py")} - {"tests", "bench"}
    assert packages == set(MAY_IMPORT)


@pytest.mark.parametrize("pkg", sorted(MAY_IMPORT))
def test_each_package_imports_only_what_the_table_allows(pkg, actual):
    bad = {q: where for q, where in actual[pkg].items() if q not in MAY_IMPORT[pkg]}
    assert not bad, f"{pkg} may import only {sorted(MAY_IMPORT[pkg])}; also imports {bad}"


def test_bus_imports_no_other_first_party_package(actual):
    assert actual["bus"] == {}


def test_rigconfig_imports_only_bus_and_rigmodel_only_bus_and_rigconfig(actual):
    assert set(actual["rigconfig"]) <= {"bus"}, actual["rigconfig"]
    assert set(actual["rigmodel"]) <= {"bus", "rigconfig"}, actual["rigmodel"]


@pytest.mark.parametrize("pkg", ["monitor", "relevitate", "dashboards"])
def test_monitor_relevitate_and_dashboards_never_reach_sim_rig(pkg, ruled, actual):
    # A plant install runs these without the simulator: not even through another package.
    path = reach(ruled, pkg)
    assert "sim_rig" not in path, (f"{pkg} reaches sim_rig through {sorted(path)}: {actual[pkg]}; code that needs "
                                   "the simulator (a study harness, an offline experiment) belongs in tools/, "
                                   "tests/ or the application")


def test_nothing_imports_ambguard(ruled, actual):
    importers = {p: actual[p]["ambguard"] for p, edges in ruled.items() if "ambguard" in edges}
    assert not importers


def test_no_cycle_between_top_level_packages(ruled):
    assert not cycles(ruled)


def readme_layout() -> dict[str, set[str]]:
    """README's layout table: {folder: packages named in its "may import" column} (backticked names)."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text.split("\n## Layout\n", 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in section.splitlines() if ln.startswith("|")]
    header = [c.strip() for c in rows[0].strip("|").split("|")]
    col = header.index("may import")
    out = {}
    for ln in rows[2:]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        for folder in re.findall(r"`([a-z_]+)/`", cells[0]):
            out[folder] = set(re.findall(r"`([a-z_]+)`", cells[col]))
    return out


def test_the_readme_layout_table_states_the_allowed_graph():
    table = readme_layout()
    assert {p: table.get(p) for p in MAY_IMPORT} == {p: set(v) for p, v in MAY_IMPORT.items()}


def first_party_skips(source: str, filename: str = "<src>") -> list[int]:
    """Lines where a test module would skip, rather than fail, when one of our own packages does not import:
    `pytest.importorskip("<first-party>...")`, or an `import` of ours inside `try: ... except ImportError` (pure)."""
    lines = []
    for node in ast.walk(ast.parse(source, filename)):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "importorskip"
                and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
                and node.args[0].value.split(".")[0] in FIRST_PARTY):
            lines.append(node.lineno)
        if isinstance(node, ast.Try) and any(
                isinstance(h.type, ast.Name) and h.type.id in ("ImportError", "ModuleNotFoundError")
                for h in node.handlers):
            body = ast.Module(body=node.body, type_ignores=[])
            if imported_packages(ast.unparse(body)):
                lines.append(node.lineno)
    return lines


def test_the_scanner_finds_skips_on_our_own_imports():
    assert first_party_skips('import pytest\nm = pytest.importorskip("monitor.core")\n') == [2]
    assert first_party_skips("try:\n    import sim_rig.scenarios\nexcept ImportError:\n    pass\n") == [1]
    assert first_party_skips('import pytest\nm = pytest.importorskip("rerun")\n') == []
    assert first_party_skips("try:\n    import fcntl\nexcept ImportError:\n    pass\n") == []


def test_no_test_skips_when_one_of_our_packages_fails_to_import():
    # A broken first-party module must fail the suite, not skip the tests that use it.
    found = {f"{p.relative_to(REPO)}:{ln}" for d in ("tests", "bench") for p in sorted((REPO / d).rglob("*.py"))
             for ln in first_party_skips(p.read_text(encoding="utf-8"), str(p))}
    assert not found, sorted(found)
