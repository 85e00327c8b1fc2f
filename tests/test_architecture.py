"""The code's shape: no robot's joint name in the library's code, imports one way (no cycle, layers)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from wbc.config import available_robots, load_config

REPO = Path(__file__).resolve().parents[1]
SOURCES = ("wbc", "tasks")
SIDE_WORDS = ("left", "right")

#: The layers, lowest first: a module may import its own layer's and lower layers' modules only.
LAYERS = (
    ("robots",),
    (
        "wbc",
        "wbc.errors",
        "wbc.config",
        "wbc.model",
        "wbc.state",
        "wbc.jit",
        "wbc.jsonio",
        "wbc.realtime",
        "wbc.argtypes",
        "wbc.choices",
    ),
    ("tasks",),
    ("wbc.balance",),
    ("wbc.qp", "wbc.fastqp", "wbc.controller", "wbc.reference", "wbc.placo_backend"),
    (
        "wbc.metrics",
        "wbc.closed_loop",
        "wbc.sim",
        "wbc.mocap",
        "wbc.plots",
        "wbc.video",
        "wbc.audit",
        "wbc.record",
    ),
    ("wbc.outputs", "wbc.live", "wbc.pipeline", "wbc.standing", "wbc.learning"),
    ("wbc.cli",),
)


def _sources(*roots: str) -> list[Path]:
    return sorted(p for r in roots for p in (REPO / r).rglob("*.py"))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _joint_patterns(name: str) -> list[re.Pattern]:
    """The joint's name, and where it has a side word, the name with the side formatted in (f"{s}_knee")."""
    pats = [re.compile(re.escape(name))]
    # its stem without the side and the "_joint" suffix, when that still names one robot's joint (two words or
    # more, no index: "shoulder_pitch" of G1's "left_shoulder_pitch_joint", not TALOS's "leg_4")
    words = [w for w in name.removesuffix("_joint").split("_") if w not in SIDE_WORDS]
    if len(words) >= 2 and not any(w.isdigit() for w in words):
        pats.append(re.compile(r"(?<![A-Za-z0-9])" + re.escape("_".join(words)) + r"(?![A-Za-z0-9])"))
    for side in SIDE_WORDS:
        if side in name:
            head, _, tail = name.partition(side)
            pats.append(re.compile(re.escape(head) + r"\{[^}]*\}" + re.escape(tail)))
    return pats


def joint_name_hits(roots=SOURCES, robots=None) -> list[str]:
    """Every place in the code under `roots` that names a joint of a shipped robot."""
    names = sorted({j for r in robots or available_robots() for j in load_config(r).joints})
    pats = [(n, p) for n in names for p in _joint_patterns(n)]
    hits = []
    for path in _sources(*roots):
        for lineno, line in enumerate(path.read_text().splitlines(), 1):
            for name, pat in pats:
                if pat.search(line):
                    hits.append(f"{path.relative_to(REPO)}:{lineno}: {name}: {line.strip()}")
    return hits


def test_no_joint_name_of_a_robot_in_the_code():
    hits = joint_name_hits()
    assert not hits, "joint names belong in robots/*.toml ([roles], [groups]):\n" + "\n".join(hits)


def test_the_joint_name_check_finds_a_formatted_name(tmp_path):
    """The check sees a joint named through its side (the ankle damping did: f"{s}_ankle_pitch_joint")."""
    g1 = load_config("g1")
    pat = _joint_patterns(g1.role("left", "ankle_flexion"))
    assert any(p.search('robot.indices((f"{s}_ankle_pitch_joint",))') for p in pat)
    assert not any(p.search('cfg.role(s, "ankle_flexion")') for p in pat)


def import_graph(roots=("wbc", "tasks", "robots")) -> dict[str, set[str]]:
    """module -> the project modules it imports (at any depth in the file: lazy imports count)."""
    files = {_module_name(p): p for p in _sources(*roots)}
    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    pkg = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    pkg = pkg[: len(pkg) - (node.level - 1)]
                    base = ".".join(pkg + ([base] if base else []))
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            for t in targets:
                while t and t not in files:  # `from pkg import name`: the module pkg.name, else pkg
                    t = t.rpartition(".")[0]
                if t and t != mod:
                    deps.add(t)
        graph[mod] = deps
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _unit(mod: str) -> str:
    """The package-level node of a module: `robots`, `tasks`, a subpackage of wbc, or a module of wbc."""
    parts = mod.split(".")
    if parts[0] in ("robots", "tasks"):
        return parts[0]
    return ".".join(parts[:2])


def package_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for mod, deps in graph.items():
        u = _unit(mod)
        out.setdefault(u, set()).update(_unit(d) for d in deps if _unit(d) != u)
    return out


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    level = {name: i for i, names in enumerate(LAYERS) for name in names}
    bad = []
    for mod, deps in sorted(graph.items()):
        u = _unit(mod)
        if u not in level:
            bad.append(f"{mod}: in no layer of tests/test_architecture.LAYERS")
            continue
        for d in sorted(deps):
            du = _unit(d)
            if du != u and level.get(du, len(LAYERS)) > level[u]:
                bad.append(f"{mod} (layer {level[u]}) imports {d} (layer {level.get(du)})")
    return bad


def test_no_import_cycle_between_modules():
    cycles = _cycles(import_graph())
    assert not cycles, f"import cycles between modules: {cycles}"


def test_no_import_cycle_between_packages():
    cycles = _cycles(package_graph(import_graph()))
    assert not cycles, (
        f"import cycles between packages (robots, tasks, wbc's subpackages and modules): {cycles}"
    )


def test_imports_go_one_way_through_the_layers():
    bad = layer_violations(import_graph())
    assert not bad, "imports against the layers:\n" + "\n".join(bad)


def test_the_cycle_check_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


@pytest.mark.parametrize("robot", available_robots())
def test_every_robot_names_its_joint_roles(robot):
    cfg = load_config(robot)
    for side in ("left", "right"):
        for role in ("hip_flexion", "hip_abduction", "knee", "ankle_flexion", "ankle_inversion"):
            assert cfg.role(side, role) in cfg.groups[f"{side}_leg"]
