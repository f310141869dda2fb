"""Read a report page's tables back: every cell's ``data-col``, ``data-value``, ``data-std`` and text."""

from html.parser import HTMLParser
from pathlib import Path


class _Rows(HTMLParser):
    """Rows of every table: lists of (data-col, data-value, data-std, text)."""

    def __init__(self):
        super().__init__()
        self.tables, self.headers, self._cell, self._th = {}, {}, None, None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self._t = self.tables.setdefault(a["id"][2:], [])
            self._h = self.headers.setdefault(a["id"][2:], [])
        elif tag == "th":
            self._th = ""
        elif tag == "tr":
            self._row = {}
            self._t.append(self._row)
        elif tag == "td":
            self._cell = [a.get("data-col"), a.get("data-value"), a.get("data-std"), ""]

    def handle_data(self, data):
        if self._cell is not None:
            self._cell[3] += data
        if self._th is not None:
            self._th += data

    def handle_endtag(self, tag):
        if tag == "th":
            self._h.append(self._th)
            self._th = None
        elif tag == "td":
            self._row[self._cell[0]] = self._cell
            self._cell = None


def parse(index: Path, headers: bool = False):
    """``{table name: [row {data-col: [col, value, std, text]}]}`` (and ``{table: [header texts]}``)."""
    p = _Rows()
    p.feed(index.read_text(encoding="utf-8"))
    rows = {k: [r for r in v if r] for k, v in p.tables.items()}
    return (rows, p.headers) if headers else rows
