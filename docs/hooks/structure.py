"""MkDocs hook of the architecture page: the package's rooms and their import graph, from the source.

``architecture.md`` holds two markers the build replaces, so the page cannot drift from the
code: ``<!-- rooms -->`` becomes a table of the sub-packages (each one's docstring and its
modules with the first line of theirs) and ``<!-- room-graph -->`` a mermaid drawing of the
imports between rooms. The graph is read with ``ast`` (nothing is imported), counting the
imports inside functions too; ``tests/test_architecture.py`` checks it with the same
functions (no cycle, every arrow down :data:`LAYERS`).
"""

from __future__ import annotations

import ast
import logging
import pathlib

log = logging.getLogger("mkdocs.hooks.structure")

PACKAGE = pathlib.Path(__file__).resolve().parents[2] / "atr_jax"
ROOMS_MARKER = "<!-- rooms -->"
GRAPH_MARKER = "<!-- room-graph -->"
# the rooms from the bottom up: a room imports only rooms before it in this order
LAYERS = ("util", "model", "planning", "grasp", "atr", "reports", "runs", "bench", "cli")


def modules(package: pathlib.Path = PACKAGE) -> dict[str, pathlib.Path]:
    """``{dotted name: path}`` of every module of ``package`` (a folder)."""
    out = {}
    for p in sorted(package.rglob("*.py")):
        parts = p.relative_to(package.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def imported(name: str, path: pathlib.Path, known: set[str]) -> set[str]:
    """Every module of ``known`` that ``name`` (at ``path``) imports, anywhere in it.

    ``from P import x`` imports the module ``P.x`` where there is one, else ``P`` itself."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package, one level up per extra dot
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            targets = [
                f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names
            ]
        else:
            continue
        out |= {t for t in targets if t in known or t.split(".")[0] == "benchmarks"}
    return out - {name}


def import_graph(package: pathlib.Path = PACKAGE) -> dict[str, set[str]]:
    """``{module: the modules (of the package, or benchmarks.*) it imports}``."""
    mods = modules(package)
    return {name: imported(name, path, set(mods)) for name, path in mods.items()}


def room_of(module: str) -> str:
    """The room of a dotted module name: its sub-package (``atr_jax.model.hand`` ->
    ``model``), a top-level module itself (``atr_jax.cli`` -> ``cli``), ``""`` for the
    package's ``__init__``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def room_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """The imports between rooms (``{room: the rooms it imports}``; an import of the package
    itself, for ``__version__``, is no arrow)."""
    out: dict[str, set[str]] = {}
    for m, deps in graph.items():
        a = room_of(m)
        if not a:
            continue
        out.setdefault(a, set())
        out[a] |= {b for d in deps if d.startswith("atr_jax.") and (b := room_of(d)) != a}
    return out


def n_arrows(graph: dict[str, set[str]]) -> int:
    return sum(len(v) for v in graph.values())


def mermaid(rooms: dict[str, set[str]]) -> str:
    """The room graph as a mermaid flowchart (top: the command line; bottom: util)."""
    lines = ["```mermaid", "flowchart TD"]
    for a in reversed(LAYERS):
        for b in sorted(rooms.get(a, ()), key=LAYERS.index, reverse=True):
            lines.append(f"    {a} --> {b}")
    lines.append("```")
    return "\n".join(lines)


def _first_line(path: pathlib.Path) -> str:
    doc = ast.get_docstring(ast.parse(path.read_text())) or ""
    return doc.strip().splitlines()[0] if doc.strip() else ""


def rooms_table(package: pathlib.Path = PACKAGE) -> str:
    """A table of the rooms, each with its docstring and its modules' first lines."""
    rows = ["| room | what it holds | modules |", "|---|---|---|"]
    for room in LAYERS:
        folder = package / room
        if folder.is_dir():
            what = _first_line(folder / "__init__.py")
            mods = sorted(p for p in folder.glob("*.py") if p.name != "__init__.py")
        else:
            what = _first_line(package / f"{room}.py")
            mods = []
        cells = "<br>".join(f"`{p.stem}`: {_first_line(p)}" for p in mods)
        rows.append(f"| `atr_jax.{room}` | {what} | {cells} |".replace("|  |", "| |"))
    return "\n".join(rows)


def on_page_markdown(markdown, page, config, files):
    """Fill the architecture page's rooms table and room graph."""
    if page.file.src_uri != "architecture.md":
        return markdown
    for marker in (ROOMS_MARKER, GRAPH_MARKER):
        if marker not in markdown:
            log.warning("architecture.md: the marker %s is missing", marker)
    graph = import_graph()
    rooms = room_graph(graph)
    markdown = markdown.replace(ROOMS_MARKER, rooms_table())
    drawing = (
        mermaid(rooms) + f"\n\n{n_arrows(rooms)} arrows between {len(rooms)} rooms; "
        f"{n_arrows(graph)} imports between the {len(graph)} modules."
    )
    return markdown.replace(GRAPH_MARKER, drawing)
