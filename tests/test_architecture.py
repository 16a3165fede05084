"""The package's import structure, read from the source with ``ast`` (nothing is imported).

* No import cycle among ``atr_jax`` modules, counting the imports inside functions too: a
  lazy import hides a cycle from Python at start-up but not from a reader.
* The rooms (sub-packages, and the command line) import only rooms below them
  (``docs/hooks/structure.py``: ``LAYERS``), so the room graph the architecture page draws
  has no cycle; its arrows are counted, and so are the imports between modules.
* The benchmarks stand outside the library: only ``atr_jax/cli.py`` and ``atr_jax/bench/``
  import ``atr_jax.bench``, and no ``atr_jax`` module imports the ``benchmarks/`` scripts.
* Every module's docstring says in its first line what it holds, and nothing in the package
  cites an issue number.
* (The parameter count of every function, bench included: ``tests/test_api.py``.)
"""

import ast
import importlib.util
import pathlib
import re

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "atr_jax"
BENCH_IMPORTERS = ("atr_jax.cli", "atr_jax.bench")  # the CLI, and the subpackage itself


def _load_structure():
    """docs/hooks/structure.py: the import graph the architecture page draws."""
    spec = importlib.util.spec_from_file_location(
        "docs_structure", PACKAGE.parent / "docs" / "hooks" / "structure.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


structure = _load_structure()
_modules, import_graph = structure.modules, structure.import_graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as ``[a, b, ..., a]``, or None (depth-first, iterative)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    for root in sorted(graph):
        if state.get(root):
            continue
        path, stack = [root], [iter(sorted(graph.get(root, ())))]
        state[root] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            elif not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph.get(nxt, ()))))
    return None


def bench_importers(graph: dict[str, set[str]]) -> list[str]:
    """Modules outside :data:`BENCH_IMPORTERS` that import ``atr_jax.bench`` or
    ``benchmarks``."""

    def allowed(m):
        return any(m == a or m.startswith(a + ".") for a in BENCH_IMPORTERS)

    def is_bench(t):
        return t == "atr_jax.bench" or t.startswith(("atr_jax.bench.", "benchmarks"))

    return sorted(m for m, deps in graph.items() if not allowed(m) and any(map(is_bench, deps)))


def test_the_cycle_finder_finds_planted_cycles():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"x": {"a"}, "a": {"b"}, "b": {"a"}}) == ["a", "b", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"d"}, "c": {"d"}, "d": set()}) is None


def test_the_graph_sees_every_kind_of_import(tmp_path):
    pkg = tmp_path / "atr_jax"
    (pkg / "bench").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "bench" / "__init__.py").write_text("from atr_jax.bench import kernels\n")
    (pkg / "bench" / "kernels.py").write_text("from . import tables\n")
    (pkg / "bench" / "tables.py").write_text("import atr_jax.bench.kernels\n")
    (pkg / "cli.py").write_text("from atr_jax import bench\n")
    (pkg / "anneal.py").write_text("def f():\n    from atr_jax.bench import kernels\n")
    graph = import_graph(pkg)
    assert graph["atr_jax.cli"] == {"atr_jax.bench"}
    assert graph["atr_jax.bench.kernels"] == {"atr_jax.bench.tables"}  # relative import
    cycle = ["atr_jax.bench.kernels", "atr_jax.bench.tables", "atr_jax.bench.kernels"]
    assert find_cycle(graph) == cycle
    assert bench_importers(graph) == ["atr_jax.anneal"]  # the function-level import counts


def test_no_import_cycle():
    graph = import_graph()
    assert "atr_jax.planning.anneal" in graph and "atr_jax.bench.suite" in graph
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph))


# the counts at the last deliberate change: an arrow or import more must be meant (raise them
# here, and see that the drawing in docs/architecture.md still reads)
MAX_ROOM_ARROWS = 32
MAX_MODULE_IMPORTS = 267


def test_the_room_graph_is_acyclic_and_layered():
    """Every module is in a room of ``LAYERS``; every import between rooms goes down the
    layers (so the room graph has no cycle); the arrows and module imports are counted."""
    graph = import_graph()
    rooms = structure.room_graph(graph)
    assert set(rooms) == set(structure.LAYERS), sorted(rooms)
    assert find_cycle(rooms) is None, " -> ".join(find_cycle(rooms))
    up = sorted(
        f"{a} -> {b}"
        for a, deps in rooms.items()
        for b in deps
        if structure.LAYERS.index(b) >= structure.LAYERS.index(a)
    )
    assert up == [], up
    assert structure.n_arrows(rooms) <= MAX_ROOM_ARROWS < 157  # one node per module: over 150 arrows
    assert structure.n_arrows(graph) <= MAX_MODULE_IMPORTS
    # the package's __init__ and cli are the only top-level modules
    assert sorted(
        m for m in graph if m.count(".") < 2 and m.split(".")[-1] not in structure.LAYERS
    ) == ["atr_jax"]


def test_the_room_finder_and_the_drawing():
    graph = {
        "atr_jax.model.hand": {"atr_jax.util.fileio", "atr_jax"},
        "atr_jax.util.fileio": set(),
        "atr_jax.runs.driver": {"atr_jax.model.hand", "atr_jax.runs.sweep", "benchmarks.x"},
        "atr_jax.runs.sweep": set(),
        "atr_jax.cli": {"atr_jax.runs.driver"},
        "atr_jax": set(),
    }
    rooms = structure.room_graph(graph)
    assert rooms == {"model": {"util"}, "util": set(), "runs": {"model"}, "cli": {"runs"}}
    drawing = structure.mermaid(rooms)
    assert "cli --> runs" in drawing and "runs --> model" in drawing and "model --> util" in drawing
    assert structure.n_arrows(rooms) == 3


def test_only_the_cli_imports_the_benchmarks():
    assert bench_importers(import_graph()) == []


ISSUE_NUMBER = re.compile(r"\bissues?[- ]?#?\d+", re.IGNORECASE)


def test_every_module_says_what_it_holds_in_one_line():
    """Each module's docstring starts with a one-line summary (a sentence, then a blank line or
    nothing), and no docstring or comment of the package cites an issue number."""
    bad = []
    for name, path in _modules(PACKAGE).items():
        text = path.read_text()
        doc = ast.get_docstring(ast.parse(text, str(path)), clean=False)
        lines = (doc or "").splitlines()
        if not lines or not lines[0].strip():
            bad.append(f"{name}: no docstring")
        elif not lines[0].rstrip().endswith((".", "?")) or (len(lines) > 1 and lines[1].strip()):
            bad.append(f"{name}: first line is not a one-line summary: {lines[0]!r}")
        bad += [f"{name}: cites {m!r}" for m in ISSUE_NUMBER.findall(text)]
    assert not bad, "\n".join(bad)


def long_functions(source: str, limit: int) -> list[str]:
    """``name (lines)`` of every function in ``source`` longer than ``limit`` lines."""
    kinds = ast.FunctionDef | ast.AsyncFunctionDef
    return [
        f"{n.name} ({n.end_lineno - n.lineno + 1})"
        for n in ast.walk(ast.parse(source))
        if isinstance(n, kinds) and n.end_lineno - n.lineno + 1 > limit
    ]


def test_the_long_function_finder():
    src = "def f():\n" + "    x = 1\n" * 70 + "def g():\n    pass\n"
    assert long_functions(src, 60) == ["f (71)"]


def test_checkpoint_verification_is_short_functions():
    """The checkpoint module replays the loop's transitions (atr_jax/atr/loop.py) instead of
    restating them: none of its functions is over 60 lines."""
    assert long_functions((PACKAGE / "atr" / "checkpoint.py").read_text(), 60) == []


def test_the_loop_state_is_read_by_field():
    """The loop state is a typed object (:class:`atr_jax.atr.loop.LoopState`): no module indexes
    a ``state`` dict by key; only the checkpoint's JSON codec reads the JSON form."""
    bad = [
        f"{p.relative_to(PACKAGE.parent)}:{i}"
        for p in sorted(PACKAGE.rglob("*.py"))
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if 'state["' in line or "state.get(" in line
    ]
    assert bad == [], bad
