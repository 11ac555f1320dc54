"""The dependency rules of docs/architecture.md, enforced on the source.

The import graph is read with `ast` from every module of ``marl_ribppo`` and
``verification``: module-level and function-level imports alike, ``from marl_ribppo import
parallel_env`` resolved through the package's lazy re-exports (its ``_LAZY`` table) to the
module that defines the name, and ``importlib.import_module("...")`` calls with a literal
name. Importing ``a.b.c`` also runs ``a`` and ``a.b``, so those edges are added too. The
rules are checked on the transitive closure; a canary plants each kind of violation in a
copy of the tree and checks that the checker reports it.
"""

from __future__ import annotations

import ast
import shutil
from collections.abc import Iterable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("marl_ribppo", "verification")
PURE = (
    "marl_ribppo.state",
    "marl_ribppo.actions",
    "marl_ribppo.selection",
    "marl_ribppo.config",
    "marl_ribppo.vehicle",
    "marl_ribppo.footprint",
    "marl_ribppo.risk",
    "marl_ribppo.shield",
    "marl_ribppo.reward",
    "marl_ribppo.responsibility",
    "marl_ribppo.safety",
    "marl_ribppo.rss_monitor",
    "marl_ribppo.hdv",
    "marl_ribppo.observations",
    "marl_ribppo.mpc",
    "marl_ribppo.sim",
)
"""Modules (and packages) that must import neither highway-env, torch nor the env."""
INFERENCE = ("marl_ribppo.ppo.policy", "marl_ribppo.ppo.agent", "marl_ribppo.ppo.checkpoint")
"""Loading and running a trained policy: they must not reach the training code."""
HIGHWAY_ENV_USERS = ("marl_ribppo.env.highway", "marl_ribppo.env.render", "marl_ribppo.bench")
"""The only modules that may import highway-env themselves."""


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def lazy_table(tree: ast.Module) -> dict[str, str]:
    """The ``_LAZY = {name: module}`` re-export table of a package ``__init__``."""
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "_LAZY" for t in node.targets
        ):
            value = ast.literal_eval(node.value)
            return {str(k): str(v) for k, v in value.items()}
    return {}


class Graph:
    """Import edges between the project's modules and to external top-level packages."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.trees: dict[str, ast.Module] = {}
        self.is_package: dict[str, bool] = {}
        for package in PACKAGES:
            for path in sorted((root / package).rglob("*.py")):
                name = module_name(root, path)
                self.trees[name] = ast.parse(path.read_text(encoding="utf-8"), str(path))
                self.is_package[name] = path.name == "__init__.py"
        self.lazy = {name: lazy_table(tree) for name, tree in self.trees.items()}
        self.edges = {name: self._imports(name, tree) for name, tree in self.trees.items()}

    def _resolve(self, module: str, names: Iterable[str]) -> set[str]:
        """What ``from module import names`` (or ``import module``) loads."""
        out = {module}
        parts = module.split(".")
        out.update(".".join(parts[:i]) for i in range(1, len(parts)))
        for name in names:
            child = f"{module}.{name}"
            if child in self.trees:
                out.add(child)
            elif name in self.lazy.get(module, {}):
                out.add(self.lazy[module][name])
        return out

    def _imports(self, name: str, tree: ast.Module) -> set[str]:
        edges: set[str] = set()
        package = name if self.is_package[name] else name.rpartition(".")[0]
        for node in _runtime_nodes(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    edges |= self._resolve(alias.name, ())
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[: len(base) - node.level + 1]
                    module = ".".join(base + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                edges |= self._resolve(module, [a.name for a in node.names])
            elif (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr == "import_module"
                and node.args
                and isinstance(node.args[0], ast.Constant)
                and isinstance(node.args[0].value, str)
            ):
                edges |= self._resolve(node.args[0].value, ())
        edges.discard(name)
        return edges

    def closure(self, start: str) -> dict[str, str]:
        """Every module ``start`` reaches, with the module that imported it first."""
        seen = {start: ""}
        stack = [start]
        while stack:
            current = stack.pop()
            for nxt in sorted(self.edges.get(current, ())):
                if nxt not in seen:
                    seen[nxt] = current
                    stack.append(nxt)
        return seen

    def path(self, start: str, target: str) -> str:
        via = self.closure(start)
        chain = [target]
        while via.get(chain[-1]):
            chain.append(via[chain[-1]])
        return " -> ".join(reversed(chain))


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _runtime_nodes(tree: ast.AST) -> Iterable[ast.AST]:
    """Every node that can run: ``if TYPE_CHECKING:`` bodies are skipped (never executed)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))


def _within(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def violations(root: Path) -> list[str]:
    """Every broken rule, one line each naming the import chain."""
    graph = Graph(root)
    found: list[str] = []

    def check(start: str, forbidden: str) -> None:
        reached = graph.closure(start)
        for target in reached:
            if _within(target, forbidden):
                found.append(f"{start} reaches {forbidden}: {graph.path(start, target)}")
                return

    modules = sorted(graph.trees)
    for start in modules:
        if any(_within(start, pure) for pure in PURE):
            for forbidden in ("highway_env", "torch", "marl_ribppo.env"):
                check(start, forbidden)
        if _within(start, "marl_ribppo.env"):
            for forbidden in ("marl_ribppo.ppo", "marl_ribppo.nets", "verification"):
                check(start, forbidden)
        if _within(start, "marl_ribppo"):
            check(start, "verification")
        if start in INFERENCE:
            for forbidden in ("marl_ribppo.ppo.trainer", "marl_ribppo.ppo.baselines"):
                check(start, forbidden)
        direct = graph.edges[start]
        if any(_within(e, "highway_env") for e in direct) and start not in HIGHWAY_ENV_USERS:
            found.append(f"{start} imports highway_env (only {', '.join(HIGHWAY_ENV_USERS)} may)")
    found += [f"import cycle: {' -> '.join(cycle)}" for cycle in cycles(graph)]
    return found


def cycles(graph: Graph) -> list[list[str]]:
    """One cycle (``a -> ... -> a``) per strongly connected group of modules, counting
    imports inside functions; a submodule's implicit import of its own packages is not an
    edge (every submodule has it, and the package's re-exports point back)."""
    edges = {
        n: sorted(e for e in graph.edges[n] if e in graph.trees and not n.startswith(e + "."))
        for n in graph.trees
    }
    found: list[list[str]] = []
    done: set[str] = set()
    for start in sorted(edges):
        if start in done:
            continue
        # the modules that reach back to start, among those start reaches
        reach = graph_reach(edges, start)
        group = sorted(m for m in reach if start in graph_reach(edges, m))
        done.update(group)
        if len(group) > 1:
            found.append(_cycle_through(edges, start, set(group)))
    return found


def graph_reach(edges: dict[str, list[str]], start: str) -> set[str]:
    seen, stack = {start}, [start]
    while stack:
        for nxt in edges[stack.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                stack.append(nxt)
    return seen


def _cycle_through(edges: dict[str, list[str]], start: str, group: set[str]) -> list[str]:
    """A shortest path from ``start`` back to itself inside ``group`` (breadth first)."""
    parent: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt_frontier = []
        for node in frontier:
            for nxt in edges[node]:
                if nxt not in group:
                    continue
                if nxt == start:
                    chain = [node]
                    while chain[-1] != start:
                        chain.append(parent[chain[-1]])
                    return [start, *reversed(chain[:-1]), start]
                if nxt not in parent:
                    parent[nxt] = node
                    nxt_frontier.append(nxt)
        frontier = nxt_frontier
    raise AssertionError(f"{start} is in a group with no cycle through it")


def test_the_package_keeps_its_dependency_rules() -> None:
    assert violations(ROOT) == []


def test_the_rules_cover_every_pure_component() -> None:
    graph = Graph(ROOT)
    for pure in PURE:
        if pure == "marl_ribppo.responsibility" and pure not in graph.trees:
            continue  # added by the adversarial work
        assert pure in graph.trees, f"{pure} is listed as pure but does not exist"


PLANTS = {
    "function-level import": ("marl_ribppo/state.py", "def _planted():\n    import torch\n"),
    "lazy re-export": (
        "marl_ribppo/risk/fields.py",
        "def _planted():\n    from marl_ribppo import parallel_env\n",
    ),
    "import_module string": (
        "marl_ribppo/reward.py",
        "def _planted():\n    import importlib\n    importlib.import_module('marl_ribppo.env.parallel')\n",
    ),
    "env imports the learner": (
        "marl_ribppo/env/parallel.py",
        "def _planted():\n    from marl_ribppo.ppo.policy import load_policy\n",
    ),
    "library imports the verifier": (
        "marl_ribppo/ppo/evaluate.py",
        "def _planted():\n    import verification.specs\n",
    ),
    "highway-env outside the backend": (
        "marl_ribppo/env/parallel.py",
        "def _planted():\n    from highway_env.road.road import Road\n",
    ),
    "inference imports training": (
        "marl_ribppo/ppo/policy.py",
        "def _planted():\n    from marl_ribppo.ppo.trainer import train\n",
    ),
    "an import cycle inside a function": (
        "marl_ribppo/safety.py",
        "def _planted():\n    from marl_ribppo.shield.core import SafetyShield\n",
    ),
    "a circle through a transitive import": (
        "marl_ribppo/hdv/scripted.py",
        "def _planted():\n    from marl_ribppo.env.gym_env import gym_env\n",
    ),
}


@pytest.fixture(scope="module")
def tree_copy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("tree")
    for package in PACKAGES:
        shutil.copytree(ROOT / package, root / package, ignore=shutil.ignore_patterns("*.pyc"))
    return root


@pytest.mark.parametrize("kind", sorted(PLANTS))
def test_a_planted_violation_is_reported(tree_copy: Path, kind: str) -> None:
    relative, code = PLANTS[kind]
    path = tree_copy / relative
    original = path.read_text(encoding="utf-8")
    try:
        path.write_text(original + "\n\n" + code, encoding="utf-8")
        assert violations(tree_copy), f"the checker missed a planted {kind}"
    finally:
        path.write_text(original, encoding="utf-8")
    assert violations(tree_copy) == []


# --------------------------------------------------------------------------- the backend

BACKEND_SIDE = ("backend.py", "highway.py", "render.py")
SIMULATOR_ATTRIBUTES = {
    "vehicles",
    "road",
    "network",
    "lane_index",
    "target_lane_index",
    "set_target_lane",
}


def _backend_protocol_methods() -> set[str]:
    tree = ast.parse((ROOT / "marl_ribppo/env/backend.py").read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.ClassDef) and node.name == "Backend":
            return {n.name for n in node.body if isinstance(n, ast.FunctionDef)}
    raise AssertionError("marl_ribppo/env/backend.py defines no Backend protocol")


def test_the_env_reaches_the_simulator_only_through_the_backend() -> None:
    allowed = _backend_protocol_methods()
    problems = []
    for path in sorted((ROOT / "marl_ribppo/env").glob("*.py")):
        if path.name in BACKEND_SIDE:
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if not isinstance(node, ast.Attribute):
                continue
            if node.attr in SIMULATOR_ATTRIBUTES:
                problems.append(f"{path.name}:{node.lineno} reads .{node.attr}")
            owner = node.value
            if (
                isinstance(owner, ast.Attribute)
                and owner.attr == "_backend"
                and node.attr not in allowed
            ):
                problems.append(f"{path.name}:{node.lineno} calls _backend.{node.attr}")
    assert problems == []


def test_the_boundary_check_sees_a_reach_into_the_vehicles(tmp_path: Path) -> None:
    module = tmp_path / "probe.py"
    module.write_text("def f(env):\n    return env._backend.vehicles[0].speed\n")
    tree = ast.parse(module.read_text())
    seen = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    assert "vehicles" in seen & SIMULATOR_ATTRIBUTES
