"""The layout's rules (docs/architecture.md): which room may import which, no import cycles, at most
eight modules at the package's top level. Read from the source with ``ast``; every import that runs
counts, also one inside a function."""

from __future__ import annotations

import ast
from pathlib import Path

import crane_hil

PACKAGE = Path(crane_hil.__file__).parent

#: the modules at the top: anyone may import them, they import no room
FOUNDATION = {"__init__", "clock", "errors", "resources", "vectors"}

#: room -> what it may import besides the foundation: a room name, or one dotted module
ALLOWED: dict[str, set[str]] = {
    "profiles": set(),
    "model": set(),
    "sim": set(),
    "control": {"crane_hil.model.terms"},
    "config": {"crane_hil.control.params", "crane_hil.model.postures"},
    "transport": {"profiles", "sim"},
    "recording": {"control"},
    "emulator": {"profiles", "sim", "transport", "recording", "model"},
    "runtime": {"config", "control", "model", "profiles", "recording", "sim", "transport"},
    "bench": {"config", "recording", "runtime", "transport", "emulator", "sim", "model", "profiles"},
    "sweep": {"config", "control", "recording", "runtime", "sim", "model", "transport"},
    "cli": {"*"},
    "__main__": {"cli"},
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(node: ast.AST) -> bool:
    """``if TYPE_CHECKING:``: imports for type checkers only, never executed."""
    return isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING"


def _imports() -> dict[str, set[str]]:
    """module -> the crane_hil modules (or ``crane_hil.<name>`` attributes) it imports at run
    time (``if TYPE_CHECKING:`` blocks left out)."""
    out: dict[str, set[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        names: set[str] = set()
        tree = ast.parse(path.read_text(encoding="utf-8"))
        typing_only = {id(n) for block in ast.walk(tree) if _is_type_checking(block) for n in ast.walk(block)}
        for node in ast.walk(tree):
            if id(node) in typing_only:
                continue
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                if node.module == "crane_hil":
                    names.update(f"crane_hil.{a.name}" for a in node.names)
                elif node.module.startswith("crane_hil."):
                    names.add(node.module)
            elif isinstance(node, ast.Import):
                names.update(a.name for a in node.names if a.name.startswith("crane_hil."))
        out[_module_name(path)] = names
    return out


def _room(module: str) -> str:
    parts = module.split(".")
    if len(parts) == 1:
        return "__init__"
    return parts[1] if parts[1] != "__version__" else "__init__"


def test_each_room_imports_only_what_docs_architecture_allows():
    wrong = []
    for module, names in _imports().items():
        room = _room(module)
        if room in FOUNDATION:
            wrong += [f"{module} -> {n}" for n in names if _room(n) not in FOUNDATION]
            continue
        allowed = ALLOWED.get(room)
        assert allowed is not None, f"room {room!r} is not in docs/architecture.md's table"
        for name in names:
            target = _room(name)
            if target == room or target in FOUNDATION or "*" in allowed or target in allowed:
                continue
            if any(name == a or name.startswith(a + ".") for a in allowed if "." in a):
                continue
            wrong.append(f"{module} -> {name}")
    assert not wrong, "imports against docs/architecture.md:\n" + "\n".join(sorted(wrong))


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` (as a path), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_no_import_cycles_between_modules_or_rooms():
    imports = _imports()
    modules = {m: {n for n in names if n in imports and n != m} for m, names in imports.items()}
    assert _cycle(modules) is None, " -> ".join(_cycle(modules) or [])
    rooms: dict[str, set[str]] = {}
    for module, names in modules.items():
        rooms.setdefault(_room(module), set()).update(_room(n) for n in names if _room(n) != _room(module))
    assert _cycle(rooms) is None, "rooms: " + " -> ".join(_cycle(rooms) or [])


def test_at_most_eight_modules_at_the_top():
    top = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(top) <= 8, top


def test_the_checker_sees_a_cycle_and_a_forbidden_import():
    """The checks can fail: a made-up graph with a cycle, and a control module importing runtime."""
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None
    assert "runtime" not in ALLOWED["control"] and "transport" not in ALLOWED["control"]
