"""A self-contained HTML document: inline CSS, figures as base64 PNG, no script, nothing from the network.

Every string that reaches the page goes through :func:`escape` (preset names and descriptions are
user data).  The document is built from small pieces — :func:`table`, :func:`figure`,
:func:`section` — so a new report section is one function returning a string.
"""

from __future__ import annotations

import base64
import html
import io
import math
from numbers import Number

import numpy as np

__all__ = ["escape", "table", "figure", "figure_png", "section", "definition_list", "document", "STYLE"]

STYLE = """
body { font-family: system-ui, -apple-system, 'Segoe UI', Roboto, sans-serif; margin: 2em auto; max-width: 72em;
       padding: 0 1em; color: #1d232a; line-height: 1.45; }
h1 { font-size: 1.6em; border-bottom: 2px solid #3465a4; padding-bottom: .2em; }
h2 { font-size: 1.3em; margin-top: 2em; border-bottom: 1px solid #ccd; }
h3 { font-size: 1.05em; }
table { border-collapse: collapse; margin: .6em 0 1.2em; font-size: .9em; }
th, td { border: 1px solid #ccd; padding: .2em .6em; text-align: right; }
th { background: #eef2f8; }
td.text, th.text { text-align: left; }
caption { caption-side: top; text-align: left; font-weight: 600; padding-bottom: .3em; }
figure { margin: 1em 0 2em; }
figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: .9em; color: #444; }
.note { background: #fff8e1; border-left: 4px solid #f0b400; padding: .5em 1em; }
.meta { font-size: .85em; color: #555; }
nav ul { columns: 2; }
code { background: #f3f3f3; padding: 0 .2em; }
"""


def escape(value) -> str:
    """HTML-escaped text of any value (quotes included)."""
    return html.escape(str(value), quote=True)


def _cell(value, digits: int) -> tuple[str, bool]:
    """Formatted cell text and whether it is text (left-aligned) rather than a number."""
    if isinstance(value, bool | np.bool_):
        return ("yes" if value else "no"), True
    if isinstance(value, int | np.integer):
        return str(int(value)), False
    if isinstance(value, Number):
        v = float(value)
        if math.isnan(v):
            return "–", False
        return ("0" if v == 0.0 else f"{v:.{digits}g}"), False
    return str(value), True


def table(frame, caption: str = "", digits: int = 4, index: bool = True, table_id: str | None = None) -> str:
    """A pandas DataFrame as an escaped HTML table; numbers with ``digits`` significant digits."""
    head = ([escape(frame.index.name or "")] if index else []) + [escape(c) for c in frame.columns]
    rows = []
    for key, row in frame.iterrows():
        cells = []
        if index:
            text, _ = _cell(key, digits)
            cells.append(f'<th class="text">{escape(text)}</th>')
        for value in row.tolist():
            text, is_text = _cell(value, digits)
            cells.append(f'<td class="text">{escape(text)}</td>' if is_text else f"<td>{escape(text)}</td>")
        rows.append("<tr>" + "".join(cells) + "</tr>")
    ident = f' id="{escape(table_id)}"' if table_id else ""
    cap = f"<caption>{escape(caption)}</caption>" if caption else ""
    header = "<tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr>"
    return f'<table class="data"{ident}>{cap}<thead>{header}</thead><tbody>{"".join(rows)}</tbody></table>'


def figure_png(fig, dpi: int = 100) -> bytes:
    """PNG bytes of a matplotlib Figure, saved as the plotting module laid it out (no ``bbox_inches="tight"``:
    it costs a second draw, and the plots modules fix their layouts)."""
    buffer = io.BytesIO()
    # zlib level 1: a third faster than the default for ~10 % larger files (figures are mostly flat colour)
    fig.savefig(buffer, format="png", dpi=dpi, pil_kwargs={"compress_level": 1})
    return buffer.getvalue()


def figure(png: bytes, caption: str, name: str) -> str:
    """An embedded PNG (data URI) with its caption; ``name`` becomes the element id and alt text."""
    data = base64.b64encode(png).decode("ascii")
    return (f'<figure id="fig-{escape(name)}"><img alt="{escape(name)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{escape(caption)}</figcaption></figure>")


def definition_list(items) -> str:
    """``(term, value)`` pairs as a two-column table of text."""
    rows = "".join(f'<tr><th class="text">{escape(k)}</th><td class="text">{escape(v)}</td></tr>' for k, v in items)
    return f'<table class="meta">{rows}</table>'


def section(title: str, body: str, anchor: str) -> str:
    """A titled section; ``body`` is already-escaped HTML."""
    return f'<section id="{escape(anchor)}"><h2>{escape(title)}</h2>{body}</section>'


def paragraph(text: str, css: str | None = None) -> str:
    """Escaped text as a paragraph, optionally with a CSS class (``note``, ``meta``)."""
    klass = f' class="{escape(css)}"' if css else ""
    return f"<p{klass}>{escape(text)}</p>"


def document(title: str, sections: list[tuple[str, str, str]], subtitle: str = "") -> str:
    """The whole page: ``sections`` is a list of (anchor, title, body-html)."""
    toc = "".join(f'<li><a href="#{escape(a)}">{escape(t)}</a></li>' for a, t, _ in sections)
    body = "".join(section(t, b, a) for a, t, b in sections)
    sub = f'<p class="meta">{escape(subtitle)}</p>' if subtitle else ""
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"><title>{escape(title)}</title>"
            f"<style>{STYLE}</style></head><body><h1>{escape(title)}</h1>{sub}"
            f"<nav><ul>{toc}</ul></nav>{body}</body></html>\n")
