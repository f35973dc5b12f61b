"""The package's layering: safety → replay → modules → navigation → envs → runtime →
experiments → cli, and inside envs the transforms apart from the robots.

A module imports only from its own layer or the layers before it (lazy imports inside
functions included), no import cycle joins two modules, nothing under ``cogrun/`` but the
command line imports ``cogrun.cli``, the leaf module ``cogrun.checks`` imports none of
them, the env transforms (the coordinator and its triggers) import no robot env and no robot
env imports them. Imports inside functions count as any other, so no import is lazy only to
break a cycle. The checks are run on the real tree, and on small
synthetic trees to show that each one fails when such an import is added.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

LAYERS = ("safety", "replay", "modules", "navigation", "envs", "runtime", "experiments", "cli")
# inside the envs layer: the transforms supervise any env, and no env needs them
TRANSFORMS = "cogrun.envs.transforms"
ROBOTS = ("cogrun.envs.forest", "cogrun.envs.cartpole", "cogrun.envs.ros2")
PACKAGE = Path(__file__).resolve().parents[1] / "cogrun"


def module_sources(root: Path = PACKAGE) -> dict[str, str]:
    """``{dotted module name: source}`` for every file of the package."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(root.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path.read_text()
    return out


def _within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def imports(sources: dict[str, str]) -> dict[str, set[str]]:
    """Each module's imports of the package's own modules (``from cogrun.x import y`` is an
    import of ``cogrun.x.y`` when that is a module, else of ``cogrun.x``), those inside
    functions included: with no cycle among them, no import is lazy to break one."""
    edges: dict[str, set[str]] = {}
    for name, source in sources.items():
        found = set()
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names if a.name.split(".")[0] == "cogrun"}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and \
                    node.module.split(".")[0] == "cogrun":
                for alias in node.names:
                    sub = f"{node.module}.{alias.name}"
                    found.add(sub if sub in sources else node.module)
        edges[name] = {m for m in found if m != name}
    return edges


def layer(module: str) -> int | None:
    """The module's place in :data:`LAYERS` (``None``: the package root)."""
    parts = module.split(".")
    return LAYERS.index(parts[1]) if len(parts) > 1 and parts[1] in LAYERS else None


def upward_imports(edges: dict[str, set[str]]) -> list[tuple[str, str]]:
    return sorted((m, d) for m, deps in edges.items() for d in deps
                  if layer(m) is not None and layer(d) is not None and layer(d) > layer(m))


def leaf_imports(edges: dict[str, set[str]]) -> list[tuple[str, str]]:
    """Imports of the package by a module outside the layers (``cogrun.checks``): such a
    module serves every layer, so it may import none of them."""
    return sorted((m, d) for m, deps in edges.items() for d in deps
                  if m != "cogrun" and layer(m) is None)


def cli_imports(edges: dict[str, set[str]]) -> list[str]:
    return sorted(m for m, deps in edges.items() if m != "cogrun.cli"
                  and any(d == "cogrun.cli" or d.startswith("cogrun.cli.") for d in deps))


def transform_robot_imports(edges: dict[str, set[str]]) -> list[tuple[str, str]]:
    """Imports between the env transforms and the robot envs, either way."""
    def side(m: str) -> str | None:
        if _within(m, TRANSFORMS):
            return "transforms"
        return "robots" if any(_within(m, r) for r in ROBOTS) else None
    return sorted((m, d) for m, deps in edges.items() for d in deps
                  if side(m) and side(d) and side(m) != side(d))


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def test_the_package_imports_only_downward_with_no_cycle_and_never_the_cli():
    edges = imports(module_sources())
    assert len(edges) > 40 and "cogrun.navigation.planner" in edges  # the tree was read
    assert upward_imports(edges) == []
    assert cycles(edges) == []
    assert cli_imports(edges) == []
    assert leaf_imports(edges) == [] and "cogrun.checks" in edges
    assert transform_robot_imports(edges) == []
    assert "cogrun.envs.transforms.coordinator" in edges and "cogrun.envs.forest.env" in edges


SYNTHETIC = {
    "cogrun": "",
    "cogrun.safety": "import math\nfrom cogrun.checks import check_integer\n",
    "cogrun.checks": "",
    "cogrun.replay": "",
    "cogrun.replay.memory": "from cogrun.safety import SafetySet\n",
    "cogrun.navigation": "from cogrun.replay import memory\n",
    "cogrun.envs": "from cogrun.envs.coordinator import SafetyCoordinator\n",
    "cogrun.envs.coordinator": "from cogrun.replay import memory\nfrom cogrun import safety\n",
    "cogrun.envs.transforms": "from cogrun.safety import SafetySet\n",
    "cogrun.envs.forest": "from cogrun.navigation import memory\n",
    "cogrun.experiments": "",
    "cogrun.experiments.runner": "from cogrun.envs import SafetyCoordinator\n",
    "cogrun.cli": "from cogrun.experiments import runner\n",
}


def test_the_synthetic_tree_passes():
    edges = imports(SYNTHETIC)
    assert edges["cogrun.replay.memory"] == {"cogrun.safety"}
    assert edges["cogrun.envs.coordinator"] == {"cogrun.replay.memory", "cogrun.safety"}
    assert edges["cogrun.safety"] == {"cogrun.checks"}
    assert (upward_imports(edges), cycles(edges), cli_imports(edges),
            leaf_imports(edges), transform_robot_imports(edges)) == ([], [], [], [], [])


@pytest.mark.parametrize("module, added, check", [
    # a lower layer reaching up, also from inside a function
    ("cogrun.replay.memory", "def f():\n    from cogrun.envs import coordinator\n", "up"),
    ("cogrun.safety", "import cogrun.experiments.runner\n", "up"),
    ("cogrun.navigation", "def f():\n    from cogrun.envs import forest\n", "up"),
    # two modules of one layer importing each other
    ("cogrun.envs", "", "cycle"),
    # the library importing its own command line
    ("cogrun.experiments.runner", "from cogrun.cli import main\n", "cli"),
    # the leaf utility module reaching into a layer
    ("cogrun.checks", "from cogrun.replay import memory\n", "leaf"),
    # the transforms and the robots importing each other
    ("cogrun.envs.transforms", "from cogrun.envs.forest import ForestNav\n", "robot"),
    ("cogrun.envs.forest", "import cogrun.envs.transforms\n", "robot"),
])
def test_each_check_fails_when_such_an_import_is_added(module, added, check):
    tree = dict(SYNTHETIC)
    if check == "cycle":
        tree["cogrun.envs.coordinator"] += "from cogrun.envs import other\n"
        tree["cogrun.envs.other"] = "from cogrun.envs.coordinator import SafetyCoordinator\n"
    else:
        tree[module] += added
    edges = imports(tree)
    results = {"up": upward_imports(edges), "cycle": cycles(edges), "cli": cli_imports(edges),
               "leaf": leaf_imports(edges), "robot": transform_robot_imports(edges)}
    assert results[check], f"the {check} check missed it"
    if check == "cycle":
        assert ["cogrun.envs.coordinator", "cogrun.envs.other"] in results["cycle"]


def test_no_module_is_over_400_lines():
    long = {str(p.relative_to(PACKAGE)): n for p in PACKAGE.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > 400}
    assert long == {}
