"""The sim's modules import one another in layers: the layout at the bottom, no cycles anywhere.

Every import counts, also one inside a function: an import hidden in a function to dodge a cycle is
still a cycle (it was world.py <-> food.py <-> scoop_demo.py).
"""

from __future__ import annotations

import ast
from pathlib import Path

SIM = Path(__file__).resolve().parent.parent / "sim"


def sim_imports(path: Path) -> set[str]:
    """The sim modules ``path`` imports anywhere in its body (sim.x for ``from sim import x`` too)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name.startswith("sim."))
        elif isinstance(node, ast.ImportFrom) and node.module is not None and node.level == 0:
            if node.module == "sim":
                found.update(f"sim.{alias.name}" for alias in node.names)
            elif node.module.startswith("sim."):
                found.add(node.module)
    return found


def import_graph() -> dict[str, set[str]]:
    modules = {f"sim.{path.stem}": path for path in SIM.glob("*.py") if path.stem != "__init__"}
    return {name: sim_imports(path) & modules.keys() - {name} for name, path in modules.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` as a path that ends where it starts, or None."""
    state: dict[str, int] = {}  # 1 on the current path, 2 done
    path: list[str] = []

    def visit(module: str) -> list[str] | None:
        state[module] = 1
        path.append(module)
        for imported in sorted(graph[module]):
            if state.get(imported) == 1:
                return [*path[path.index(imported) :], imported]
            if imported not in state and (cycle := visit(imported)) is not None:
                return cycle
        path.pop()
        state[module] = 2
        return None

    for module in sorted(graph):
        if module not in state and (cycle := visit(module)) is not None:
            return cycle
    return None


def test_the_finder_sees_a_cycle_through_an_import_inside_a_function(tmp_path: Path) -> None:
    (tmp_path / "a.py").write_text("from sim import b\n")
    (tmp_path / "b.py").write_text("def f():\n    from sim.a import x\n")
    graph = {"sim.a": sim_imports(tmp_path / "a.py"), "sim.b": sim_imports(tmp_path / "b.py")}
    assert find_cycle(graph) == ["sim.a", "sim.b", "sim.a"]


def test_no_sim_module_takes_part_in_an_import_cycle() -> None:
    assert find_cycle(import_graph()) is None


def test_the_layout_is_the_bottom_layer_and_the_furniture_sits_on_it() -> None:
    graph = import_graph()
    assert graph["sim.world"] == set(), "the table's layout imports no other part of the sim"
    assert graph["sim.furniture"] == {"sim.world"}
    assert {"sim.scoop_demo", "sim.taught_poses"}.isdisjoint(graph["sim.food"])
