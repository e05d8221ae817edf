"""MkDocs hooks (``mkdocs.yml``: ``hooks``): the tutorial's notebook pages share one style
sheet instead of each carrying the same 590 KB of nbconvert's inline CSS."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

STYLE = re.compile(r"<style[^>]*>.*?</style>", re.S)
#: the notebook pages' style blocks, by their hash: each written once into the site
_SHEETS: dict[str, str] = {}


def on_post_page(output: str, page, config) -> str:
    """Move a notebook page's large inline style blocks into shared files under
    ``assets/notebook/`` and link them."""
    if not page.file.src_uri.startswith("tutorial/0"):
        return output
    depth = page.url.count("/")
    links = []

    def move(match):
        css = match.group(0)
        if len(css) < 10_000:  # small page-specific styles stay where they are
            return css
        body = re.sub(r"^<style[^>]*>|</style>$", "", css)
        name = hashlib.sha256(body.encode()).hexdigest()[:16] + ".css"
        _SHEETS[name] = body
        links.append(f'<link rel="stylesheet" href="{"../" * depth}assets/notebook/{name}">')
        return ""

    output = STYLE.sub(move, output)
    return output.replace("</head>", "".join(links) + "</head>", 1)


def on_post_build(config) -> None:
    """Write each shared style sheet once."""
    folder = Path(config["site_dir"]) / "assets" / "notebook"
    folder.mkdir(parents=True, exist_ok=True)
    for name, css in _SHEETS.items():
        (folder / name).write_text(css)


FIELDS = re.compile(r"^<!-- fields ([\w.]+) -->$", re.M)


def fields_table(path: str) -> str:
    """The fields of the dataclass at ``path`` (``module.Class``) as one markdown table:
    name, type, default and meaning (the field's attribute docstring, its one home)."""
    import dataclasses
    import importlib

    from broil.app.flags import field_default, field_docs

    module, name = path.rsplit(".", 1)
    cls = getattr(importlib.import_module(module), name)
    docs = field_docs(cls)
    rows = ["| field | type | default | meaning |", "|---|---|---|---|"]
    for field in dataclasses.fields(cls):
        kind = field.type if isinstance(field.type, str) else getattr(
            field.type, "__name__", str(field.type))
        try:
            default = f"`{field_default(field)!r}`"
        except (TypeError, ValueError):
            default = "required"
        meaning = docs.get(field.name, "").replace("|", "\\|")
        rows.append(f"| `{field.name}` | `{kind}` | {default} | {meaning} |")
    return "\n".join(rows)


def on_page_markdown(markdown: str, page, config, files) -> str:
    """Replace each ``<!-- fields module.Class -->`` with that dataclass's fields table."""
    return FIELDS.sub(lambda match: fields_table(match.group(1)), markdown)
