"""Markdown of the reports: tables written, and pages rendered to HTML.

* :func:`md_table` -- a pipe table (cells escaped, one line each), as ``report.md``
  (:mod:`omnirobot.experiments.report`) and ``comparison.md``
  (:mod:`omnirobot.analysis.stats`) write them;
* :func:`markdown_to_html` -- a self-contained HTML page from Markdown, by markdown-it-py
  (CommonMark with pipe tables), as ``report.html``;
* :func:`anchor` -- the id of a heading (``[Claims](#claims)``).
"""

from __future__ import annotations

import html
import re
from collections.abc import Iterable, Sequence
from typing import Any

__all__ = ["anchor", "markdown_to_html", "md_table"]


def md_cell(text: Any) -> str:
    """A table cell's text: ``|`` escaped, on one line."""
    return str(text).replace("|", "\\|").replace("\n", " ")


def md_table(header: Sequence[Any], rows: Iterable[Sequence[Any]], align: str = "") -> str:
    """A Markdown pipe table, without a final newline.

    ``align`` has one letter per column: ``l`` left, ``r`` right, ``c`` centre; default
    the first column left, the others right.
    """
    header = list(header)
    align = align or ("l" + "r" * (len(header) - 1))
    seps = [":---" if a == "l" else ("---:" if a == "r" else ":---:") for a in align]
    lines = ["| " + " | ".join(md_cell(h) for h in header) + " |"]
    lines.append("| " + " | ".join(seps) + " |")
    for row in rows:
        lines.append("| " + " | ".join(md_cell(c) for c in row) + " |")
    return "\n".join(lines)


def anchor(text: str) -> str:
    """The id of a heading: lower case, runs of other characters as ``-``."""
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; max-width: 72em;
  margin: 2em auto; padding: 0 1.5em; line-height: 1.45; color: #1b1b1b; }
h1, h2, h3, h4 { line-height: 1.2; } h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; }
table { border-collapse: collapse; margin: .8em 0; font-size: .88em; }
th, td { border: 1px solid #bbb; padding: .25em .5em; vertical-align: top; }
th { background: #eee; } tr:nth-child(even) td { background: #f7f7f7; }
td.r, th.r { text-align: right; } td.c, th.c { text-align: center; }
code { background: #f1f1f1; padding: 0 .2em; font-size: .92em; }
figure { margin: 1em 0; } img { max-width: 100%; height: auto; border: 1px solid #ddd; }
.scroll { overflow-x: auto; }
"""

_ALIGN_CLASSES = {"text-align:right": "r", "text-align:center": "c"}
_COMPACT = {"bullet_list_open", "bullet_list_close", "list_item_open", "list_item_close"}


def _report_tokens(state) -> None:
    """markdown-it core rule: heading ids (for ``[Claims](#claims)``), table alignment as
    the classes of :data:`_CSS`, a paragraph holding only an image as a ``<figure>``, and
    lists on one line each."""
    tokens = state.tokens
    for i, tok in enumerate(tokens):
        if tok.type == "heading_open":
            tok.attrSet("id", anchor(tokens[i + 1].content))
        elif tok.type in ("th_open", "td_open"):
            style = tok.attrs.pop("style", None)
            if style in _ALIGN_CLASSES:
                tok.attrSet("class", _ALIGN_CLASSES[style])
        elif tok.type == "paragraph_open" and not tok.hidden:
            children = tokens[i + 1].children or []
            if len(children) == 1 and children[0].type == "image":
                tok.tag = tokens[i + 2].tag = "figure"
        elif tok.type in _COMPACT and not (tok.type == "bullet_list_close" and tok.level == 0):
            tok.block = False  # no line breaks inside a list; one after it


def _render_image(self, tokens, idx, options, env) -> str:
    """``<img>`` whose ``src`` is replaced by ``env["images"][src]`` (e.g. a data URI)."""
    tok = tokens[idx]
    src = str(tok.attrGet("src") or "")
    data = env.get("images", {}).get(src, src)
    alt = self.renderInlineAsText(tok.children or [], options, env)
    return f'<img alt="{html.escape(alt)}" src="{html.escape(data)}">'


def _render_table_open(self, tokens, idx, options, env) -> str:
    return '<div class="scroll"><table>\n'


def _render_table_close(self, tokens, idx, options, env) -> str:
    return "</table></div>\n"


def _markdown_parser():
    from markdown_it import MarkdownIt

    md = MarkdownIt("commonmark", {"html": False}).enable("table")
    md.core.ruler.push("omnirobot_report", _report_tokens)
    md.add_render_rule("image", _render_image)
    md.add_render_rule("table_open", _render_table_open)
    md.add_render_rule("table_close", _render_table_close)
    return md


def markdown_to_html(markdown: str, images: dict[str, str] | None = None, title: str = "") -> str:
    """Convert Markdown (CommonMark with pipe tables, raw HTML escaped) to a self-contained
    HTML page, with markdown-it-py.

    Images get ``src`` replaced by ``images[src]`` (e.g. a data URI), and an image alone
    in its paragraph becomes a ``<figure>``; headings get ids (:func:`anchor`), so that
    ``[text](#id)`` links work; table cells aligned right or centre get the class ``r``
    or ``c``.
    """
    body = _markdown_parser().render(markdown, {"images": images or {}})
    head = (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{html.escape(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
    )
    return head + body + "</body>\n</html>\n"
