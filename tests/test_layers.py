"""The house rules of docs/architecture.md, checked on the source: every module sits in a room,
rooms are layered, a module imports only its own layer or lower ones, and no imports go round in a
circle (imports inside functions count too: hiding a tie in a function does not remove it)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "evaedge"

# Rooms from the bottom up: a module may import its own layer and the ones below it.
LAYERS = [
    ["evaedge", "evaedge.errors", "evaedge.units", "evaedge.fileio"],
    ["evaedge.contract", "evaedge.uvg"],
    ["evaedge.events", "evaedge.native", "evaedge.onnx"],
    ["evaedge.io"],
    ["evaedge.synth", "evaedge.evaluation"],
    ["evaedge.runtime"],
    ["evaedge.models"],
    ["evaedge.export"],
    ["evaedge.commands"],
    ["evaedge.cli"],
]
TOP_LEVEL_LIMIT = 8  # modules at the top of evaedge/ besides __init__, cli and errors


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _imports(name: str, path: Path, modules: dict) -> set[str]:
    """The evaedge modules `name` imports anywhere in its file (a `from pkg import sub` counts as
    pkg.sub when sub is a module)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "evaedge":
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                found.add(sub if sub in modules else target)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == "evaedge")
    found.discard(name)
    return found


def _layer(name: str) -> int:
    best, depth = None, -1
    for level, rooms in enumerate(LAYERS):
        for room in rooms:
            if (name == room or name.startswith(room + ".")) and room.count(".") > depth:
                best, depth = level, room.count(".")
    assert best is not None, f"{name} is in no room of docs/architecture.md (add it to LAYERS)"
    return best


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: {m for m in _imports(name, path, modules) if m in modules}
            for name, path in modules.items()}


def test_every_module_is_in_a_room_and_imports_no_higher_layer():
    upward = [f"{a} (layer {_layer(a)}) imports {b} (layer {_layer(b)})"
              for a, deps in _graph().items() for b in sorted(deps) if _layer(b) > _layer(a)]
    assert not upward, "imports of a higher layer:\n" + "\n".join(upward)


def test_no_import_circles():
    graph = _graph()
    circles = [c for c in _strongly_connected(graph) if len(c) > 1]
    assert not circles, "import circles: " + "; ".join(" <-> ".join(sorted(c)) for c in circles)


def test_few_modules_stay_at_the_top():
    top = sorted(p.stem for p in PACKAGE.glob("*.py") if p.stem not in ("__init__", "cli", "errors"))
    assert len(top) <= TOP_LEVEL_LIMIT, f"{len(top)} loose modules at the top of evaedge/: {top}"


def test_the_checks_catch_a_circle_and_an_upward_import():
    """The two checks above would fail on a bad graph (so a pass means something)."""
    assert [sorted(c) for c in _strongly_connected({"a": {"b"}, "b": {"a"}, "c": set()}) if len(c) > 1] \
        == [["a", "b"]]
    assert _layer("evaedge.uvg") < _layer("evaedge.runtime.stream") < _layer("evaedge.commands.run")


def _strongly_connected(graph: dict[str, set[str]]) -> list[set[str]]:
    """Tarjan's algorithm, iterative (the graph is small, but recursion depth is not ours to set)."""
    index, low, on_stack, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter[0]
                    counter[0] += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                part = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    part.add(member)
                    if member == node:
                        break
                out.append(part)
    return out
