"""A self-contained HTML page: inline CSS, PNGs beside it, no script, every user string escaped.

Build a :class:`Page` of :class:`Section` s holding :class:`Text`, :class:`Table` and
:class:`Figure` blocks; :func:`render_html` returns the text of ``index.html`` and
:func:`table_csvs` the CSV text of every table (``<name>.csv``).  Numeric cells carry
their full-precision value in ``data-value`` so tests and scripts can read exact
numbers back from the page.
"""

from __future__ import annotations

import html
import math
import re
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

CSS = """
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;color:#1d232a;margin:0;background:#fafbfc}
main{max-width:1300px;margin:0 auto;padding:18px 28px 40px}
h1{font-size:1.6em;margin:.4em 0 .2em}h2{font-size:1.25em;margin:1.6em 0 .4em;border-bottom:2px solid #d8dee4;padding-bottom:.15em}
h3{font-size:1.05em;margin:1.2em 0 .3em}
p{margin:.4em 0;max-width:80ch}.note{background:#fff8e1;border-left:4px solid #f2b600;padding:.5em .8em;max-width:none}
.warn{background:#fdecea;border-left:4px solid #d93025;padding:.5em .8em;max-width:none}
nav a{margin-right:1em}
.tw{overflow-x:auto;margin:.6em 0 1em}
table{border-collapse:collapse;font-size:13px;font-variant-numeric:tabular-nums;background:#fff}
caption{caption-side:top;text-align:left;font-weight:600;padding:.3em 0}
th,td{border:1px solid #d0d7de;padding:3px 7px;white-space:nowrap}
th{background:#eef1f4;font-weight:600;text-align:center}td.n{text-align:right}td.t{text-align:left}td.tl{text-align:left;white-space:normal;max-width:44ch;min-width:20ch}
tbody tr:nth-child(even){background:#f6f8fa}td.bad{color:#b3261e}
figure{display:inline-block;margin:.5em 1em 1em 0;vertical-align:top;background:#fff;border:1px solid #d0d7de;padding:6px}
figure img{display:block;max-width:100%;height:auto}figcaption{font-size:13px;color:#444;max-width:560px;padding-top:4px}
footer{margin-top:2.5em;border-top:1px solid #d0d7de;padding-top:.6em;font-size:12.5px;color:#555}
footer dt{font-weight:600;float:left;clear:left;width:9em}footer dd{margin-left:9.5em;font-family:ui-monospace,monospace;word-break:break-all}
"""


@dataclass
class Text:
    text: str
    kind: str = "p"  # p | note | warn


@dataclass
class Table:
    """A DataFrame shown as a table and written as ``<name>.csv``.

    ``labels``: column -> (group, label); consecutive columns of one group share a
    header cell.  ``pm``: value column -> its 1-sigma column, shown as ``v ± s``
    (both stay separate in the CSV).  ``digits``: column -> decimals (default 3 for
    floats).
    """

    name: str
    df: pd.DataFrame
    caption: str = ""
    labels: dict = field(default_factory=dict)
    pm: dict = field(default_factory=dict)
    digits: dict = field(default_factory=dict)
    links: dict = field(default_factory=dict)  # column -> anchor prefix: cell links to #<prefix><value>


@dataclass
class Figure:
    file: str  # PNG file name beside index.html
    caption: str
    width: int | None = None
    height: int | None = None
    id: str = ""  # anchor, for links from tables


@dataclass
class Section:
    title: str
    blocks: list = field(default_factory=list)
    id: str = ""


@dataclass
class Page:
    title: str
    intro: list = field(default_factory=list)  # Text blocks
    sections: list = field(default_factory=list)
    provenance: dict = field(default_factory=dict)


#: C0/C1 control characters (not tab, newline, carriage return): invalid in HTML text
_CONTROL = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f]")


def esc(x) -> str:
    r"""HTML-escape ``x``; control characters are shown as ``\xNN`` rather than passed through."""
    return html.escape(_CONTROL.sub(lambda m: f"\\x{ord(m.group()):02x}", str(x)), quote=True)


def fmt_number(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    if not math.isfinite(v):
        return str(v)
    a = abs(v)
    if a != 0 and (a < 0.5 * 10 ** (-digits) or a >= 1e7):  # would print as 0, or too wide
        return f"{v:.{max(digits - 1, 1)}e}"
    return f"{v:.{digits}f}"


def _is_num(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _header(t: Table, cols) -> str:
    lab = [t.labels.get(c, (None, c)) for c in cols]
    if not any(g for g, _ in lab):
        return "<tr>" + "".join(f'<th scope="col">{esc(l)}</th>' for _, l in lab) + "</tr>"
    top, i = [], 0
    while i < len(cols):
        g = lab[i][0]
        j = i
        while j + 1 < len(cols) and g and lab[j + 1][0] == g:
            j += 1
        if g:
            top.append(f'<th colspan="{j - i + 1}" scope="colgroup">{esc(g)}</th>')
        else:
            top.append(f'<th rowspan="2" scope="col">{esc(lab[i][1])}</th>')
        i = j + 1
    low = "".join(f'<th scope="col">{esc(l)}</th>' for g, l in lab if g)
    return "<tr>" + "".join(top) + "</tr><tr>" + low + "</tr>"


def render_table(t: Table) -> str:
    hidden = set(t.pm.values())
    cols = [c for c in t.df.columns if c not in hidden]
    out = [f'<div class="tw"><table id="t-{esc(t.name)}" data-csv="{esc(t.name)}.csv">']
    if t.caption:
        out.append(f"<caption>{esc(t.caption)}</caption>")
    out.append("<thead>" + _header(t, cols) + "</thead><tbody>")
    for rec in t.df.to_dict("records"):
        cells = []
        for c in cols:
            v = rec[c]
            d = t.digits.get(c, 3)
            if _is_num(v):
                s = fmt_number(v, d)
                attr = f' data-col="{esc(c)}" data-value="{esc(repr(float(v)) if not isinstance(v, (int, np.integer)) else int(v))}"'
                sd = rec.get(t.pm[c]) if c in t.pm else None
                if s and sd is not None and _is_num(sd) and math.isfinite(float(sd)):
                    s += f" ± {fmt_number(sd, d)}"
                    attr += f' data-std="{esc(repr(float(sd)))}"'
                cells.append(f'<td class="n"{attr}>{esc(s)}</td>')
            elif isinstance(v, (bool, np.bool_)):
                cells.append(f'<td class="{"n" if v else "n bad"}" data-col="{esc(c)}">{"yes" if v else "no"}</td>')
            else:
                s = "" if v is None or (isinstance(v, float) and math.isnan(v)) or v is pd.NA else str(v)
                body = f'<a href="#{esc(t.links[c] + s)}">{esc(s)}</a>' if c in t.links and s and f"{t.links[c]}{s}" in _anchors else esc(s)
                cells.append(f'<td class="{"tl" if len(s) > 24 else "t"}" data-col="{esc(c)}">{body}</td>')
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table></div>")
    return "".join(out)


def _block(b) -> str:
    if isinstance(b, Text):
        cls = "" if b.kind == "p" else f' class="{esc(b.kind)}"'
        return f"<p{cls}>{esc(b.text)}</p>"
    if isinstance(b, Table):
        return render_table(b)
    if isinstance(b, Figure):
        wh = f' width="{int(b.width)}" height="{int(b.height)}"' if b.width and b.height else ""
        fid = f' id="{esc(b.id)}"' if b.id else ""
        return f'<figure{fid}><img src="{esc(b.file)}" alt="{esc(b.caption)}"{wh}><figcaption>{esc(b.caption)}</figcaption></figure>'
    if isinstance(b, Section):
        return f"<h3>{esc(b.title)}</h3>" + "".join(_block(x) for x in b.blocks)
    raise TypeError(f"unknown block {type(b).__name__}")


_anchors: set = set()  # figure ids of the page being rendered (a link is made only to an existing anchor)


def render_html(page: Page) -> str:
    """The text of ``index.html``."""
    _anchors.clear()
    _anchors.update(b.id for b in iter_blocks(page) if isinstance(b, Figure) and b.id)
    parts = [
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">",
        '<meta name="viewport" content="width=device-width,initial-scale=1">',
        f"<title>{esc(page.title)}</title><style>{CSS}</style></head><body><main>",
        f"<h1>{esc(page.title)}</h1>",
        *(_block(b) for b in page.intro),
    ]
    if len(page.sections) > 1:
        parts.append("<nav>" + "".join(f'<a href="#{esc(s.id or f"s{i}")}">{esc(s.title)}</a>' for i, s in enumerate(page.sections)) + "</nav>")
    for i, s in enumerate(page.sections):
        parts.append(f'<section id="{esc(s.id or f"s{i}")}"><h2>{esc(s.title)}</h2>')
        parts.extend(_block(b) for b in s.blocks)
        parts.append("</section>")
    if page.provenance:
        parts.append("<footer><dl>" + "".join(f"<dt>{esc(k)}</dt><dd>{esc(v)}</dd>" for k, v in page.provenance.items()) + "</dl></footer>")
    parts.append("</main></body></html>\n")
    return "".join(parts)


def iter_blocks(page: Page):
    """Every block on the page, sub-sections flattened."""

    def walk(blocks):
        for b in blocks:
            yield b
            if isinstance(b, Section):
                yield from walk(b.blocks)

    yield from walk(page.intro)
    for s in page.sections:
        yield from walk(s.blocks)


def iter_tables(page: Page):
    return (b for b in iter_blocks(page) if isinstance(b, Table))


def table_csvs(page: Page) -> dict[str, str]:
    """``{file name: CSV text}`` of every table on the page (full precision; text cells that a
    spreadsheet would run as formulas prefixed with ``'``, :func:`crest.schemas.formula_safe`)."""
    from ..schemas import formula_safe

    out = {}
    for t in iter_tables(page):
        if f"{t.name}.csv" in out:
            raise ValueError(f"two tables named {t.name!r}")
        out[f"{t.name}.csv"] = formula_safe(t.df).to_csv(index=False, lineterminator="\n")
    return out
