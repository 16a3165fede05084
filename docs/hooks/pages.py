"""MkDocs hooks of the documentation site: the generated configuration reference, and run folders.

* ``configuration.md`` holds the marker ``<!-- runconfig-reference -->``; the build replaces it
  with a table of every setting of :class:`atr_jax.atr.config.RunConfig` (nested settings such as
  ``hold.check`` by their dotted names; type, the three presets' values, and the field's text
  from its class's docstring), so the page cannot drift from the
  code. A field without text in the docstring is a warning, so ``mkdocs build --strict`` fails.
* ``api.md`` holds the marker ``<!-- public-api -->``; the build replaces it with a table of
  ``atr_jax.__all__`` (each name, its docstring's first line, where it is defined).
* Docstrings use Sphinx roles (``:func:`name```); the API pages show them as plain code.
* The study folders (``docs/cpu_run/`` ...) hold run outputs as a run wrote them; their
  ``report.md`` files link figures and MJCF files that were not committed. Such links to files
  missing from the docs folder become plain text there (and only there).
"""

from __future__ import annotations

import logging
import posixpath
import re
from pathlib import Path

log = logging.getLogger("mkdocs.hooks.pages")

MARKER = "<!-- runconfig-reference -->"
API_MARKER = "<!-- public-api -->"
STUDY_FOLDERS = ("cpu_run/", "cpu_seeds/", "paper_h100/", "paper_seeds/", "shadow_hand/")
_ROLE = re.compile(r":(?:func|class|mod|data|attr|meth|obj|exc|const):(<code>)~?")
_LINK = re.compile(r"(!?)\[([^\]]*)\]\(([^)\s]+)\)")


def field_docs(doc: str) -> dict[str, str]:
    """``{field: text}`` from the ``Attributes:`` section of a Google-style class docstring
    (an entry ``a, b: text`` documents both fields)."""
    out: dict[str, str] = {}
    names: list[str] = []
    in_section = False
    for line in doc.splitlines():
        if line.strip() == "Attributes:":
            in_section = True
            continue
        if not in_section:
            continue
        m = re.match(r"^\s{2,6}([A-Za-z_][\w, ]*):\s*(.*)$", line)
        if m and len(line) - len(line.lstrip()) <= 6:
            names = [n.strip() for n in m.group(1).split(",")]
            for n in names:
                out[n] = m.group(2).strip()
        elif line.strip() and names:
            for n in names:
                out[n] += " " + line.strip()
        elif not line.strip() and out:
            continue
    return out


def _value(v) -> str:
    """A field value as it is written in a TOML config file."""
    if v is None:
        return "(none)"
    if isinstance(v, bool):
        return "`true`" if v else "`false`"
    if isinstance(v, str):
        return f'`"{v}"`'
    if isinstance(v, tuple):
        names = [x if isinstance(x, str) else getattr(x, "name", str(x)) for x in v]
        return f"{len(names)}: " + ", ".join(f"`{n}`" for n in names)
    if isinstance(v, float) and v.is_integer() and abs(v) < 1e15:
        return f"`{v:.1f}`"
    return f"`{v}`"


def _type(t) -> str:
    s = t if isinstance(t, str) else getattr(t, "__name__", str(t))
    return "`" + s.replace("typing.", "").replace("atr_jax.model.mjcf_hand.", "") + "`"


def _cell(text: str) -> str:
    """Docstring text as a table cell: Sphinx roles (``:class:`~a.B```) as code, pipes escaped."""
    text = re.sub(r":\w+:`~?([^`]+)`", lambda m: f"`{m.group(1)}`", text)
    return text.replace("``", "`").replace("|", "\\|")


def config_reference() -> str:
    """The markdown table of every :class:`~atr_jax.atr.config.RunConfig` field."""
    from atr_jax.atr import config

    presets = [p for p in config.PRESET_NAMES if p in config.PRESETS]
    head = "| field | type | " + " | ".join(f"`{p}`" for p in presets) + " | meaning |"
    rows = [head, "|" + "---|" * (len(presets) + 3)]
    for f in config.FIELDS:  # nested settings (hold.check) in their place, dotted
        text = field_docs(f.owner.__doc__ or "").get(f.field.name, "")
        if not text:
            log.warning(
                "configuration.md: %s.%s has no text in the class docstring",
                f.owner.__name__,
                f.field.name,
            )
        vals = " | ".join(_value(config.PRESETS[p].value(f.name)) for p in presets)
        rows.append(f"| `{f.name}` | {_type(f.field.type)} | {vals} | {_cell(text)} |")
    return "\n".join(rows)


def public_api() -> str:
    """The markdown table of ``atr_jax.__all__``: each public name, the first line of its
    docstring and where it is defined (a link to that module's entry on the page)."""
    import inspect

    import atr_jax

    rows = ["| name | what | defined in |", "|---|---|---|"]
    for name in atr_jax.__all__:
        if name.startswith("__"):
            continue
        obj = getattr(atr_jax, name)
        line = (inspect.getdoc(obj) or "").strip().splitlines()[0]
        where = f"{obj.__module__}.{obj.__qualname__}"
        rows.append(f"| `atr_jax.{name}` | {_cell(line)} | [`{where}`](#{where}) |")
    return "\n".join(rows)


def _unlink_missing(markdown: str, src_uri: str, docs_dir: str) -> str:
    """``markdown`` of a run folder's page with links to files absent from ``docs_dir`` as text."""
    here = posixpath.dirname(src_uri)

    def fix(m: re.Match) -> str:
        bang, text, target = m.groups()
        path = target.split("#")[0]
        if not path or "://" in path or path.startswith(("/", "mailto:")):
            return m.group(0)
        if (Path(docs_dir) / posixpath.normpath(posixpath.join(here, path))).exists():
            return m.group(0)
        return f"{text or path} (`{path}`, not kept here)" if bang else f"{text}"

    return _LINK.sub(fix, markdown)


def on_page_markdown(markdown, page, config, files):
    """Fill the configuration reference; unlink a run folder's missing files."""
    src = page.file.src_uri
    if src == "configuration.md":
        if MARKER not in markdown:
            log.warning("configuration.md: the marker %s is missing", MARKER)
        return markdown.replace(MARKER, config_reference())
    if src == "api.md":
        if API_MARKER not in markdown:
            log.warning("api.md: the marker %s is missing", API_MARKER)
        return markdown.replace(API_MARKER, public_api())
    if src.startswith(STUDY_FOLDERS) and not src.endswith("README.md"):
        return _unlink_missing(markdown, src, config["docs_dir"])
    return markdown


def on_page_content(html, page, config, files):
    """Sphinx roles in rendered docstrings (``:func:<code>x</code>``) as plain code."""
    return _ROLE.sub(r"\1", html)
