"""OptiTrack Motive CSV exports (contract 2, ``[tracker] format = "motive"``): read and write.

The layout Motive documents ("Data Export: CSV", format versions 1.2x)::

    Format Version,1.23,Take Name,take-01,...,Length Units,Millimeters,Coordinate Space,Global
    (blank)
    ,Type,Marker,Marker,Marker,Rigid Body,...
    ,Name,Subject:disk1,Subject:disk1,Subject:disk1,...
    ,ID,1,1,1,...
    ,,Position,Position,Position,Rotation,...
    Frame,Time (Seconds),X,Y,Z,...
    0,0.000000,12.5,1003.2,-44.1,...

The first row holds ``key, value`` pairs (``Length Units``: Meters, Centimeters,
Millimeters or Inches).  The header rows are found by the word in their first
two cells (``Type``, ``Name``, ``ID``; the axis row starts with ``Frame``; the
row just above it says ``Position`` / ``Rotation`` per column), so a file with
the older layout (labels in the first cell) reads too.  A marker's column
triplet is the ``Marker`` columns of that name (``Rigid Body Marker``
constraint columns only when it has no ``Marker`` columns: they repeat the last
known position through an occlusion).  Names may carry an asset prefix
(``Subject:disk3``); the part after the last ``:`` is the marker's name.  An
empty cell is a frame where the marker was not seen.  Parsed with the csv
module, cell by cell: Motive repeats names across columns (and values such as
the frame rate ``120.000000`` in the metadata row), which a table reader that
wants unique column names refuses.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._errors import CrestInputError

#: metres per ``Length Units`` value
LENGTH_UNITS = {"meters": 1.0, "centimeters": 1e-2, "millimeters": 1e-3, "inches": 0.0254}


@dataclass
class MotiveMarker:
    name: str  # without the asset prefix
    frames: np.ndarray  # (F, 3) m, NaN where not seen
    rows: list = field(default_factory=list)  # spreadsheet row of each frame

    @property
    def seen(self) -> np.ndarray:
        return np.all(np.isfinite(self.frames), axis=1)

    @property
    def n_seen(self) -> int:
        return int(np.sum(self.seen))

    @property
    def mean(self) -> np.ndarray:
        """(3,) m, mean over the frames where it is seen (NaN if never)."""
        f = self.frames[self.seen]
        return f.mean(axis=0) if len(f) else np.full(3, np.nan)

    @property
    def spread(self) -> float:
        """RMS distance [m] of its frames from their mean (0 for one frame, NaN if never seen)."""
        f = self.frames[self.seen]
        return float(np.sqrt(np.mean(np.sum((f - f.mean(axis=0)) ** 2, axis=1)))) if len(f) else math.nan


@dataclass
class MotiveTake:
    path: Path
    metadata: dict
    unit: float  # m per file unit
    n_frames: int
    markers: dict  # name -> MotiveMarker


def _cells(row):
    return [c.strip() for c in row]


def read_motive(path) -> MotiveTake:
    """Read one Motive CSV export; positions in metres.  Bad content raises CrestInputError (file, row, field)."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except FileNotFoundError:
        raise CrestInputError(path, "Motive export not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise CrestInputError(path, f"cannot read: {e}") from None
    try:
        rows = [_cells(r) for r in csv.reader(io.StringIO(text))]
    except csv.Error as e:
        raise CrestInputError(path, f"cannot parse CSV: {e}") from None
    if not rows or not rows[0] or rows[0][0] != "Format Version":
        raise CrestInputError(path, "not a Motive CSV export: the first row must start with 'Format Version'", row=1)
    first = rows[0]
    meta = {first[i]: first[i + 1] for i in range(0, len(first) - 1, 2) if first[i]}
    units = meta.get("Length Units")
    if units is None:
        raise CrestInputError(path, "no 'Length Units' in the header row (export with header information on)", row=1, field="Length Units")
    if units.lower() not in LENGTH_UNITS:
        raise CrestInputError(path, f"unknown length unit {units!r} (Meters, Centimeters, Millimeters or Inches)", row=1, field="Length Units")
    unit = LENGTH_UNITS[units.lower()]

    def label_row(word):
        for i, r in enumerate(rows[1:], start=1):
            if any(c == word for c in r[:2]):
                return i
        raise CrestInputError(path, f"no {word!r} header row", field=word)

    i_type, i_name = label_row("Type"), label_row("Name")
    i_frame = next((i for i, r in enumerate(rows) if r and r[0] == "Frame"), None)
    if i_frame is None:
        raise CrestInputError(path, "no 'Frame, Time (Seconds), X, Y, Z, ...' header row", field="Frame")
    width = len(rows[i_frame])

    def cell(i, j):
        r = rows[i]
        return r[j] if j < len(r) else ""

    kind_row = i_frame - 1
    groups: dict[tuple, dict] = {}  # (type, name) -> {axis: column}
    for j in range(2, width):
        typ, raw = cell(i_type, j), cell(i_name, j)
        if typ not in ("Marker", "Rigid Body Marker") or cell(kind_row, j) != "Position":
            continue
        axis = cell(i_frame, j).upper()
        if axis not in ("X", "Y", "Z"):
            continue
        name = raw.rsplit(":", 1)[-1].strip()
        g = groups.setdefault((typ, name), {})
        if axis in g:
            raise CrestInputError(path, f"marker {raw!r} has two {axis} columns (marker names must be unique)", row=i_name + 1, field=raw)
        g[axis] = j
    chosen = {}
    for (typ, name), g in groups.items():
        if len(g) != 3:
            raise CrestInputError(path, f"marker {name!r} lacks a position column ({', '.join(a for a in 'XYZ' if a not in g)})", row=i_frame + 1, field=name)
        if typ == "Marker" or name not in chosen:
            chosen[name] = (typ, g)
    data = [(i, r) for i, r in enumerate(rows[i_frame + 1 :], start=i_frame + 2) if any(r)]
    markers = {}
    for name, (_, g) in chosen.items():
        F = np.full((len(data), 3), np.nan)
        for f, (rownum, r) in enumerate(data):
            vals = [r[g[a]] if g[a] < len(r) else "" for a in "XYZ"]
            if all(v == "" for v in vals):
                continue
            if any(v == "" for v in vals):
                continue  # a partial triplet: not seen in this frame
            for a, v in zip("XYZ", vals):
                try:
                    x = float(v)
                except ValueError:
                    raise CrestInputError(path, f"not a number: {v!r}", row=rownum, field=f"{name} {a}") from None
                if not math.isfinite(x):
                    raise CrestInputError(path, f"must be finite, got {v!r}", row=rownum, field=f"{name} {a}")
            F[f] = [float(v) * unit for v in vals]
        markers[name] = MotiveMarker(name=name, frames=F, rows=[rn for rn, _ in data])
    return MotiveTake(path=path, metadata=meta, unit=unit, n_frames=len(data), markers=markers)


def motive_text(
    markers: dict, *, take_name: str = "take", units: str = "Millimeters", frame_rate: float = 120.0, subject: str = "Subject",
    rigid_bodies: dict | None = None, unlabeled: dict | None = None,
) -> str:
    """A Motive-layout CSV export of ``markers`` {name: (F, 3) positions [m], NaN = not seen}.

    ``rigid_bodies`` {name: (F, 7) quaternion x, y, z, w and position [m]} come first,
    as Motive writes them; ``unlabeled`` {name: (F, 3)} markers last, with no asset prefix.

    Values are written in ``units`` at full precision (``repr``; Motive writes 6
    decimals, crest's round-trip test wants agreement to 1e-9 mm), one ``Marker``
    triplet per marker named ``subject:name``.
    """
    unit = LENGTH_UNITS[units.lower()]
    rigid_bodies, unlabeled = rigid_bodies or {}, unlabeled or {}
    cols = []  # (type, name, id, kind, axis, values (F,), scale)
    for i, (n, v) in enumerate(rigid_bodies.items(), start=1):
        v = np.atleast_2d(v)
        for a, ax in enumerate("XYZW"):
            cols.append(("Rigid Body", n, str(i), "Rotation", ax, v[:, a], 1.0))
        for a, ax in enumerate("XYZ"):
            cols.append(("Rigid Body", n, str(i), "Position", ax, v[:, 4 + a], unit))
    for group, prefix in ((markers, f"{subject}:"), (unlabeled, "")):
        for n, v in group.items():
            v = np.atleast_2d(v)
            for a, ax in enumerate("XYZ"):
                cols.append(("Marker", prefix + n, prefix + n, "Position", ax, v[:, a], unit))
    F = max((len(c[5]) for c in cols), default=0)
    rate = f"{frame_rate:.6f}"
    meta = [
        "Format Version", "1.23", "Take Name", take_name, "Take Notes", "", "Capture Frame Rate", rate,
        "Export Frame Rate", rate, "Capture Start Time", "2026-01-01 12.00.00.000 PM", "Capture Start Frame", "0",
        "Total Frames in Take", str(F), "Total Exported Frames", str(F), "Rotation Type", "Quaternion",
        "Length Units", units, "Coordinate Space", "Global",
    ]
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(meta)
    w.writerow([])
    for label, idx in (("Type", 0), ("Name", 1), ("ID", 2)):
        w.writerow(["", label] + [c[idx] for c in cols])
    w.writerow(["", ""] + [c[3] for c in cols])
    w.writerow(["Frame", "Time (Seconds)"] + [c[4] for c in cols])
    for f in range(F):
        w.writerow([str(f), f"{f / frame_rate:.6f}"] + ["" if not np.isfinite(c[5][f]) else repr(float(c[5][f]) / c[6]) for c in cols])
    return out.getvalue()
