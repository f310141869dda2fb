"""``crest ingest``: tracked markers + ``tensions.csv`` -> ``shapes.parquet`` + ``tensions.parquet``.

Kind ``tendon-tracker``.  Marker ``k`` (1-based) sits on disk ``disks_mm[k-1]``
(contract 2: the first disk may be at 0.0, on the base).  Markers come from
``tracker.csv`` (``[tracker] format = "crest"``, in ``units`` mm or m) or from
one OptiTrack Motive export per case, ``tracker/<case>.csv`` (``format =
"motive"``, :mod:`crest.schemas._motive`: each marker averaged over the frames
where it is seen).  With ``[tracker] base_markers_mm`` the positions are in the
tracker's own frame: each case is registered rigidly onto the base frame by
least squares over its base markers (:func:`crest.estimation._registration.kabsch`)
before anything else.  With ``[tracker] base_fixed`` (default true: the robot's
base and the tracker stay put between cases, as on a bench; crest's own key, the
contract is silent) the cases whose own fits agree with one common registration
(:func:`crest.estimation._registration.pool_registrations`: an F test of each
case against the others, the base-marker noise estimated from the per-case fit
residuals) are all registered by the fit through every one of their base markers
-- about ``1 / n`` of one case's error covariance; a case whose base moved keeps
its own fit and gets a warning with the deviation in mm and degrees.

Outputs in DIR: ``shapes.parquet`` (one row per disk marker seen, ``point =
k - 1``, ``s_mm`` the disk's arc length, base frame), ``tensions.parquet``
(``case, tendon, tension_N``, crest.toml order), ``markers.parquet`` (one row
per case and expected marker: ``case, marker, kind`` disk|base, ``seen``,
``n_frames``, ``spread_mm`` (Motive: RMS over the take), ``residual_mm`` (base
markers: distance from the registered position)) and, with base markers,
``registration.parquet`` (``case, n_markers, rms_mm, max_mm, worst_marker,
rotation_deg, translation_mm``: the case's own rigid fit; ``registration`` pooled |
own | failed: the registration applied, ``n_pooled`` the cases in the common one,
``deviation_deg`` / ``deviation_mm`` the case's own fit minus the common one (of
the other pooled cases for a pooled case) at the base origin, ``statistic`` /
``bound`` its F test, ``noise_mm`` the base-marker noise estimated over all cases).

Per-case isolation: a bad row of ``tracker.csv`` / ``tensions.csv`` (empty cell,
not a number, non-finite, unknown marker or tendon, listed twice), a bad Motive
file, a registration residual above ``[tracker] registration_max_mm``, too few
markers to be observable, positions a backbone of this length cannot reach,
or missing / negative tensions fail only that case (``failures.parquet``, stage
``ingest``, the reason naming file, row and field); the others are written.
A case missing some disk markers is kept, fitted with the ones it has, and says
so.  Only a file-level problem (no such file, unparseable, a missing column)
fails the whole input, with one line.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..schemas import SHAPES_COLUMNS, CrestInputError, check_case_id, load_config, read_csv, typed_frame
from .._files import atomic_write_parquet
from ..engine import output_dir, record_failures

TENSIONS_PARQUET_COLUMNS = {"case": "string", "tendon": "string", "tension_N": "float64"}
MARKERS_COLUMNS = {"case": "string", "marker": "string", "kind": "string", "seen": "bool", "n_frames": "int64", "spread_mm": "float64", "residual_mm": "float64"}
REGISTRATION_COLUMNS = {
    "case": "string", "n_markers": "int64", "rms_mm": "float64", "max_mm": "float64", "worst_marker": "string",
    "rotation_deg": "float64", "translation_mm": "float64",
    # the registration applied (pooled | own | failed) and the case's own fit against the common one
    "registration": "string", "n_pooled": "int64", "deviation_deg": "float64", "deviation_mm": "float64",
    "statistic": "float64", "bound": "float64", "noise_mm": "float64",
}
#: false-alarm probability of the test of one case against the common registration (F(6, dof) quantile)
POOL_ALPHA = 1e-3
KIND = "tendon-tracker"
#: slack on the reach tests, in units of the registration prior (a few sigma) [-]
REACH_SIGMAS = 5.0
#: metres per tracker.csv unit
UNITS = {"mm": 1e-3, "m": 1.0}
#: the dataset files ingest reads (relative to DATASET)
INGEST_INPUTS = ("crest.toml", "cases.csv", "tracker.csv", "tensions.csv", "tracker/*.csv")
_DISK_RE = re.compile(r"^(?:disk)?([0-9]+)$", re.IGNORECASE)


class CaseError(ValueError):
    """One case cannot be ingested; ``str`` is the reason (file, row, field)."""


def _reason(file, message, *, row=None, field=None) -> str:
    return str(CrestInputError(file, message, row=row, field=field))


def _tendon_config(dataset):
    cfg = load_config(Path(dataset) / "crest.toml")
    if cfg.kind != KIND:
        raise CrestInputError(Path(dataset) / "crest.toml", f"crest ingest reads kind {KIND}, got {cfg.kind!r}", field="[dataset] kind")
    return cfg


def case_list(dataset, tracker_cases) -> list[str]:
    """Cases of ``cases.csv`` if present (in its order), else those of the tracker data."""
    path = Path(dataset) / "cases.csv"
    if path.exists():
        df = read_csv(path, {"case": "str"}, what="cases file")
        for i, c in enumerate(df["case"]):
            check_case_id(c, path, row=i + 2)
        dup = df["case"][df["case"].duplicated()]
        if len(dup):
            raise CrestInputError(path, "case listed twice", case=str(dup.iloc[0]), field="case")
        return [str(c) for c in df["case"]]
    return list(dict.fromkeys(tracker_cases))


@dataclass
class CaseMarkers:
    """One case's raw markers, source frame and file units converted to metres."""

    source: str  # file name for messages
    case: str = ""
    disks: dict = field(default_factory=dict)  # 0-based disk index -> (3,) m
    base: dict = field(default_factory=dict)  # base-marker name -> (3,) m
    frames: dict = field(default_factory=dict)  # marker label -> frames where seen
    spread: dict = field(default_factory=dict)  # marker label -> m (Motive)
    residuals: dict = field(default_factory=dict)  # base-marker name -> m, after registration
    notes: list = field(default_factory=list)
    error: str | None = None


def marker_label(kind, key) -> str:
    """``markers.parquet``'s ``marker``: the disk number (1-based) or the base marker's name."""
    return str(key + 1) if kind == "disk" else str(key)


def _classify(name: str, D: int, base_names) -> tuple:
    """``("disk", index)`` | ``("base", name)`` | ``("beyond", k)`` | ``(None, None)`` for a marker name."""
    if name in base_names:
        return "base", name
    m = _DISK_RE.fullmatch(name)
    if m:
        k = int(m.group(1))
        return ("disk", k - 1) if 1 <= k <= D else ("beyond", k)
    return None, None


def _str_cells(path, columns, what):
    """A CSV with every cell as stripped text; file-level checks (exists, parses, columns) raise."""
    df = read_csv(path, {}, what=what)
    for col in columns:
        if col not in df.columns:
            raise CrestInputError(path, f"missing column (needs {', '.join(columns)})", field=col)
    for col in columns:
        df[col] = df[col].astype(str).str.strip()
    df["row"] = np.arange(len(df)) + 2
    return df


def _number(v: str, file, row, col) -> float:
    if v == "":
        raise CaseError(_reason(file, "empty value", row=row, field=col))
    try:
        x = float(v)
    except ValueError:
        raise CaseError(_reason(file, f"not a number: {v!r}", row=row, field=col)) from None
    if not math.isfinite(x):
        raise CaseError(_reason(file, f"not a finite number: {v!r}", row=row, field=col))
    return x


def _rows_by_case(df, path, orphans):
    """``{case: rows}``; a row with no (or an unusable) case id goes to ``orphans`` [(case, reason)]."""
    out = {}
    for r in df.itertuples(index=False):
        c = r.case
        if c == "":
            orphans.append(("*", _reason(path.name, "empty value (row ignored: its case is unknown)", row=r.row, field="case")))
            continue
        try:
            check_case_id(c, path.name, row=r.row)
        except CrestInputError as e:
            orphans.append((c, str(e)))
            continue
        out.setdefault(c, []).append(r)
    return out


def _crest_case(cfg, rows, path) -> CaseMarkers:
    tr = cfg.tracker
    D = len(cfg.robot.disks)
    unit = UNITS[tr.units]
    cm = CaseMarkers(source=path.name)
    try:
        for r in rows:
            kind, key = _classify(r.marker, D, tr.base_marker_names)
            if kind is None:
                known = f"1-{D}" + (f" or a base marker ({', '.join(tr.base_marker_names)})" if tr.base_markers else "")
                raise CaseError(_reason(path.name, f"unknown marker {r.marker!r} (markers are {known})", row=r.row, field="marker"))
            if kind == "beyond":
                raise CaseError(_reason(path.name, f"marker {key} is beyond the {D} disks (markers are 1-based)", row=r.row, field="marker"))
            xyz = np.array([_number(getattr(r, c), path.name, r.row, c) for c in ("x_mm", "y_mm", "z_mm")]) * unit
            store = cm.disks if kind == "disk" else cm.base
            if key in store:
                raise CaseError(_reason(path.name, f"marker {r.marker!r} listed twice", row=r.row, field="marker"))
            store[key] = xyz
            cm.frames[marker_label(kind, key)] = 1
    except CaseError as e:
        cm.error = str(e)
    return cm


def _motive_case(cfg, path) -> CaseMarkers:
    from ..schemas._motive import read_motive

    tr = cfg.tracker
    D = len(cfg.robot.disks)
    rel = f"tracker/{path.name}"
    cm = CaseMarkers(source=rel)
    try:
        take = read_motive(path)
    except CrestInputError as e:
        cm.error = str(CrestInputError(rel, e.message, row=e.row, field=e.field))
        return cm
    for name, mk in take.markers.items():
        kind, key = _classify(name, D, tr.base_marker_names)
        if kind == "beyond":
            cm.error = _reason(rel, f"marker {name!r}: disk {key} is beyond the {D} disks", field=name)
            return cm
        if kind is None or mk.n_seen == 0:
            continue  # other assets, unlabeled markers; a marker never seen is missing
        store = cm.disks if kind == "disk" else cm.base
        if key in store:
            cm.error = _reason(rel, f"two markers are named {name!r} (asset prefixes aside)", field=name)
            return cm
        store[key] = mk.mean
        label = marker_label(kind, key)
        cm.frames[label] = mk.n_seen
        cm.spread[label] = mk.spread
        if mk.spread > tr.spread_max:
            cm.notes.append(
                f"{rel}: marker {name!r} moves during the take: RMS spread {mk.spread * 1e3:.2f} mm over {mk.n_seen} frames "
                f"(above [tracker] spread_max_mm = {tr.spread_max * 1e3:g}); its mean is used"
            )
    return cm


def min_disk_markers(n_loads: int) -> int:
    """Fewest disk markers that leave a case's fit a residual degree of freedom: ``3 n > 4 K + 6``.

    The unknowns beyond the priors are the K Gaussians' 4 parameters and the 6 of the
    registration twist; with ``3 n <= 4 K + 6`` the fit can pass through every marker and
    the noise level (and so every reported sigma) is not determined.
    """
    return (4 * n_loads + 6) // 3 + 1


def _own_fit(cfg, cm):
    """``(names, fit)``: ``cm``'s own rigid fit through its base markers (residuals into
    ``cm.residuals``); raises CaseError when too few are seen or they lie on a line."""
    from ..estimation import kabsch

    tr = cfg.tracker
    names = [n for n in tr.base_marker_names if n in cm.base]
    missing = [n for n in tr.base_marker_names if n not in cm.base]
    if len(names) < 3:
        raise CaseError(
            f"{cm.source}: base marker(s) {', '.join(missing)} missing: the rigid registration needs three or more "
            f"of {', '.join(tr.base_marker_names)} (seen: {', '.join(names) or 'none'})"
        )
    if missing:
        cm.notes.append(f"{cm.source}: base marker(s) {', '.join(missing)} missing: registered with {', '.join(names)}")
    target = dict(tr.base_markers)
    try:
        fit = kabsch(np.array([cm.base[n] for n in names]), np.array([target[n] for n in names]))
    except ValueError as e:
        raise CaseError(f"{cm.source}: base markers {', '.join(names)}: {e}") from None
    cm.residuals = dict(zip(names, fit.residuals))
    return names, fit


def _residual_error(cfg, cm, fit):
    """The failure reason when a base marker is further than ``registration_max`` from its registered position, else None."""
    tr, res = cfg.tracker, cm.residuals
    bad = [n for n in res if res[n] > tr.registration_max]
    if not bad:
        return None
    return (
        f"{cm.source}: registration residual above [tracker] registration_max_mm = {tr.registration_max * 1e3:g} at base marker(s) "
        + ", ".join(f"{n} ({res[n] * 1e3:.2f} mm)" for n in bad)
        + f" (RMS {fit.rms * 1e3:.2f} mm over {len(res)}): a base marker moved, is mislabelled, or base_markers_mm is wrong"
    )


def _registrations(cfg, cases, raw):
    """``({case: RigidFit to apply | reason it failed}, registration rows, moved-base notes {case: note})``.

    Each case's own rigid fit first (a residual above the bound fails the case); then, with
    ``[tracker] base_fixed`` (default), :func:`crest.estimation._registration.pool_registrations`
    over the cases that passed: the ones consistent with one common registration use the fit
    through all their base markers, a case whose base moved keeps its own (and a warning).
    """
    from ..estimation import rotation_angle
    from ..estimation._registration import pool_registrations

    tr = cfg.tracker
    target = dict(tr.base_markers)
    chosen, fits, rows, notes = {}, {}, {}, {}
    for case in cases:
        cm = raw.get(case)
        if cm is None or cm.error:
            continue
        cm.case = case
        try:
            names, fit = _own_fit(cfg, cm)
        except CaseError as e:
            chosen[case] = str(e)
            continue
        res = cm.residuals
        worst = max(res, key=res.get)
        rows[case] = [case, len(names), fit.rms * 1e3, res[worst] * 1e3, worst, math.degrees(rotation_angle(fit.R)), float(np.linalg.norm(fit.t)) * 1e3]
        err = _residual_error(cfg, cm, fit)
        if err:
            chosen[case] = err
            rows[case] += ["failed", 0, math.nan, math.nan, math.nan, math.nan, math.nan]
        else:
            chosen[case] = fit
            fits[case] = names
    ok = list(fits)
    pool = None
    if tr.base_fixed and len(ok) >= 2:
        pool = pool_registrations(
            [np.array([raw[c].base[n] for n in fits[c]]) for c in ok], [np.array([target[n] for n in fits[c]]) for c in ok],
            alpha=POOL_ALPHA, noise_floor=1e-3 * tr.sigma,
        )
    n_pooled = int(pool.pooled.sum()) if pool is not None else 0
    for i, c in enumerate(ok):
        if pool is None:
            rows[c] += ["own", 0, math.nan, math.nan, math.nan, math.nan, math.nan]
            continue
        d = pool.deviation[i]
        dev = [math.degrees(float(np.linalg.norm(d[:3]))), float(np.linalg.norm(d[3:])) * 1e3, float(pool.statistic[i]), pool.bound, pool.noise * 1e3]
        if pool.pooled[i]:
            chosen[c] = pool.fit
            rows[c] += ["pooled", n_pooled, *dev]
        else:
            rows[c] += ["own", n_pooled, *dev]
            if not n_pooled:
                notes[c] = (
                    f"{raw[c].source}: the cases' base markers do not agree on one common registration (no two pass the "
                    f"test against each other; base-marker noise {pool.noise * 1e3:.3f} mm): registered through its own base markers alone"
                )
            else:
                notes[c] = (
                    f"{raw[c].source}: the base moved against the other {n_pooled} cases' common registration: by {dev[1]:.2f} mm / "
                    f"{dev[0]:.3f} deg (F statistic {dev[2]:.1f} above {pool.bound:.1f}, base-marker noise {dev[4]:.3f} mm): registered "
                    "through its own base markers alone (set [tracker] base_fixed = false to register every case on its own)"
                )
    return chosen, [rows[c] for c in cases if c in rows], notes


def _case_positions(cfg, case, cm, n_loads, registration):
    """``(D, 3)`` base-frame positions [m], NaN where missing, or raise CaseError.

    ``registration``: the RigidFit to apply (base markers; a string: why it failed), or None."""
    rc = cfg.robot
    D = len(rc.disks)
    if cm.error:
        raise CaseError(cm.error)
    if cfg.tracker.base_markers:
        if isinstance(registration, str):
            raise CaseError(registration)
        cm.disks = {k: registration.apply(p) for k, p in cm.disks.items()}
    pos = np.full((D, 3), np.nan)
    for k, p in cm.disks.items():
        pos[k] = p
    seen = np.nonzero(np.all(np.isfinite(pos), axis=1))[0]
    missing = [str(k + 1) for k in range(D) if k not in set(seen)]
    need = min_disk_markers(n_loads)
    if len(seen) < need:
        raise CaseError(
            f"{cm.source}: only {len(seen)} of the {D} disk markers seen"
            + (f" (missing: {', '.join(missing)})" if missing else "")
            + f": {n_loads} load(s) need at least {need} (3 per marker must exceed the 4 per load + 6 registration unknowns)"
        )
    if missing:
        cm.notes.append(f"{cm.source}: disk marker(s) {', '.join(missing)} missing: fitted with the {len(seen)} seen")
    # reach: a backbone that barely stretches cannot put disk k further than s_k from the base,
    # nor two disks further apart than their arc-length difference
    tol = REACH_SIGMAS * (cfg.tracker.registration + cfg.tracker.sigma)
    s = np.asarray(rc.disks)
    dist = np.linalg.norm(pos[seen], axis=1)
    j = int(np.argmax(dist - s[seen]))
    if dist[j] > s[seen[j]] + tol:
        k = int(seen[j])
        raise CaseError(
            f"{cm.source}: marker {k + 1} is {dist[j] * 1e3:.1f} mm from the base but its disk is at s = {s[k] * 1e3:.1f} mm "
            "(tracker frame far from the base frame: give [tracker] base_markers_mm; or not the units of [tracker] units?)"
        )
    for a, b in zip(seen[:-1], seen[1:]):
        chord = float(np.linalg.norm(pos[b] - pos[a]))
        ds = s[b] - s[a]
        if chord > ds + 2 * REACH_SIGMAS * cfg.tracker.sigma or (b == a + 1 and chord < 0.3 * ds):
            raise CaseError(
                f"{cm.source}: markers {a + 1} and {b + 1} are {chord * 1e3:.2f} mm apart but their disks {ds * 1e3:.1f} mm "
                "(units must be mm, or say [tracker] units = \"m\"; markers in disk order?)"
            )
    return pos


def _tensions(cfg, rows, path):
    names = cfg.robot.tendon_names
    tau = np.full(len(names), np.nan)
    for r in rows:
        if r.tendon not in names:
            raise CaseError(_reason(path.name, f"unknown tendon {r.tendon!r} (crest.toml has {', '.join(names)})", row=r.row, field="tendon"))
        j = names.index(r.tendon)
        if not np.isnan(tau[j]):
            raise CaseError(_reason(path.name, f"tendon {r.tendon!r} listed twice", row=r.row, field="tendon"))
        t = _number(r.tension_N, path.name, r.row, "tension_N")
        if t < 0:
            raise CaseError(_reason(path.name, f"tension must not be negative, got {t:g} N", row=r.row, field="tension_N"))
        tau[j] = t
    missing = [n for n, t in zip(names, tau) if np.isnan(t)]
    if missing:
        raise CaseError(f"{path.name}: no tension for tendon(s) {', '.join(missing)}")
    return tau


def _n_loads(dataset, cfg):
    from ._cases import case_roles

    role, per_case = case_roles(dataset)
    return lambda case: 0 if role.get(case, "test") == "calibration" else per_case.get(case, cfg.estimate.n_loads)


@dataclass
class Ingested:
    cfg: object
    shapes: dict  # case -> (D, 3) m, NaN rows for missing markers
    tensions: dict  # case -> (T,) N
    failures: list  # [(case, reason)]
    notes: list  # [(case, note)]: kept cases' warnings (missing markers, moving markers)
    markers: pd.DataFrame
    registration: pd.DataFrame | None


def read_tracker(dataset) -> Ingested:
    """Validate and register a tendon-tracker dataset, case by case (see the module docstring)."""
    dataset = Path(dataset)
    cfg = _tendon_config(dataset)
    tr = cfg.tracker
    D = len(cfg.robot.disks)
    failures, notes, marker_rows = [], [], []
    te_path = dataset / "tensions.csv"
    te = _str_cells(te_path, ["case", "tendon", "tension_N"], "tensions file")
    if tr.format == "crest":
        tr_path = dataset / "tracker.csv"
        df = _str_cells(tr_path, ["case", "marker", "x_mm", "y_mm", "z_mm"], "tracker file")
        by_case_tr = _rows_by_case(df, tr_path, failures)
        raw = {c: _crest_case(cfg, rows, tr_path) for c, rows in by_case_tr.items()}
    else:
        folder = dataset / "tracker"
        if not folder.is_dir():
            raise CrestInputError(folder, "folder of Motive exports not found ([tracker] format = \"motive\": one tracker/<case>.csv per case)")
        files = {p.stem: p for p in sorted(folder.glob("*.csv"))}
        raw = {}
        for c, p in files.items():
            try:
                check_case_id(c, f"tracker/{p.name}")
            except CrestInputError as e:
                failures.append((c, str(e)))
                continue
            raw[c] = _motive_case(cfg, p)
    by_case_te = _rows_by_case(te, te_path, failures)
    cases = case_list(dataset, list(raw))
    n_loads = _n_loads(dataset, cfg)
    shapes, tensions = {}, {}
    chosen, reg_rows, moved = _registrations(cfg, cases, raw) if tr.base_markers else ({}, [], {})
    labels = [("disk", k) for k in range(D)] + [("base", n) for n in tr.base_marker_names]
    for case in cases:
        cm = raw.get(case)
        pos = None
        try:
            if cm is None:
                raise CaseError("tracker.csv: no markers for this case" if tr.format == "crest" else f"tracker/{case}.csv: Motive export not found")
            cm.case = case
            pos = _case_positions(cfg, case, cm, n_loads(case), chosen.get(case))
            if case not in by_case_te:
                raise CaseError(f"{te_path.name}: no tensions for this case")
            tau = _tensions(cfg, by_case_te[case], te_path)
        except CaseError as e:
            failures.append((case, str(e)))
            pos = None
        if cm is not None and cm.error is None:
            for kind, key in labels:
                lab = marker_label(kind, key)
                res = cm.residuals.get(key, math.nan) if kind == "base" else math.nan
                marker_rows.append((case, lab, kind, lab in cm.frames, int(cm.frames.get(lab, 0)), cm.spread.get(lab, math.nan) * 1e3, res * 1e3))
        if pos is None:
            continue
        shapes[case] = pos
        tensions[case] = tau
        notes += [(case, n) for n in cm.notes] + ([(case, moved[case])] if case in moved else [])
    for case in raw:
        if case not in cases:
            failures.append((case, f"{raw[case].source}: case not listed in cases.csv"))
    markers = typed_frame(pd.DataFrame(marker_rows, columns=list(MARKERS_COLUMNS)), MARKERS_COLUMNS)
    registration = typed_frame(pd.DataFrame(reg_rows, columns=list(REGISTRATION_COLUMNS)), REGISTRATION_COLUMNS) if tr.base_markers else None
    return Ingested(cfg, shapes, tensions, failures, notes, markers, registration)


def read_tracker_dataset(dataset):
    """``(cfg, shapes, tensions, failures)`` of :func:`read_tracker` (the earlier interface)."""
    ing = read_tracker(dataset)
    return ing.cfg, ing.shapes, ing.tensions, ing.failures


def shapes_frame(cfg, shapes) -> pd.DataFrame:
    """``shapes.parquet``: one row per disk marker seen (a missing marker has no row)."""
    s_mm = np.asarray(cfg.robot.disks) * 1e3
    rows = {"case": [], "point": [], "s_mm": [], "x_mm": [], "y_mm": [], "z_mm": []}
    for case, pos in shapes.items():
        seen = np.nonzero(np.all(np.isfinite(pos), axis=1))[0]
        rows["case"] += [case] * len(seen)
        rows["point"] += [int(k) for k in seen]
        rows["s_mm"] += list(s_mm[seen])
        for i, c in enumerate(("x_mm", "y_mm", "z_mm")):
            rows[c] += list(pos[seen, i] * 1e3)
    return typed_frame(rows, SHAPES_COLUMNS)


def tensions_frame(cfg, tensions) -> pd.DataFrame:
    names = cfg.robot.tendon_names
    rows = [(case, n, float(t)) for case, tau in tensions.items() for n, t in zip(names, tau)]
    return typed_frame(pd.DataFrame(rows, columns=list(TENSIONS_PARQUET_COLUMNS)), TENSIONS_PARQUET_COLUMNS)


def ingest(dataset, out=None, *, log=print):
    """Run the stage; returns the list of ``(case, reason)`` failures (warnings are logged, not failures)."""
    from ..engine import digest_inputs

    ing = read_tracker(dataset)
    out_dir = output_dir(dataset, out)
    made_by = digest_inputs(dataset, INGEST_INPUTS)  # ensure_ingested compares it
    atomic_write_parquet(shapes_frame(ing.cfg, ing.shapes), out_dir / "shapes.parquet", inputs_digest=made_by)
    atomic_write_parquet(tensions_frame(ing.cfg, ing.tensions), out_dir / "tensions.parquet", inputs_digest=made_by)
    atomic_write_parquet(ing.markers, out_dir / "markers.parquet", inputs_digest=made_by)
    reg = out_dir / "registration.parquet"
    if ing.registration is not None:
        atomic_write_parquet(ing.registration, reg, inputs_digest=made_by)
    elif reg.exists():
        reg.unlink()
    record_failures(out_dir, "ingest", ing.failures, inputs_digest=made_by)
    for case, note in ing.notes:
        log(f"ingest: {case}: warning: {note}")
    for case, reason in ing.failures:
        log(f"ingest: {case}: {reason}")
    return ing.failures


def ensure_ingested(dataset, out=None, *, log=print) -> Path:
    """Run :func:`ingest` unless its outputs are there and were made from the dataset's current
    files: decided by content (the ``inputs_digest`` they carry against the digest of
    :data:`INGEST_INPUTS` now), never by modification times."""
    from ..engine import parquet_inputs_digest
    from ..engine import digest_inputs

    out_dir = output_dir(dataset, out)
    outs = [out_dir / "shapes.parquet", out_dir / "tensions.parquet", out_dir / "markers.parquet"]
    now = digest_inputs(dataset, INGEST_INPUTS)
    if any(parquet_inputs_digest(p) != now for p in outs):
        ingest(dataset, out, log=log)
    return out_dir


def read_ingested(out_dir, n_disks: int | None = None):
    """``(shapes {case: (D, 3) m}, tensions {case: (T,) N})`` from DIR, in file order.

    A disk marker a case did not see is a NaN row (the estimator leaves it out).
    ``n_disks`` = D (``len(disks_mm)``); default: the highest ``point`` in the file + 1.
    """
    out_dir = Path(out_dir)
    sh = pd.read_parquet(out_dir / "shapes.parquet")
    te = pd.read_parquet(out_dir / "tensions.parquet")
    D = int(n_disks) if n_disks is not None else (int(sh["point"].max()) + 1 if len(sh) else 0)
    shapes = {}
    for c, g in sh.groupby("case", sort=False):
        pos = np.full((D, 3), np.nan)
        pos[g["point"].to_numpy(int)] = g[["x_mm", "y_mm", "z_mm"]].to_numpy(float) * 1e-3
        shapes[str(c)] = pos
    tensions = {str(c): g["tension_N"].to_numpy(float) for c, g in te.groupby("case", sort=False)}
    return shapes, tensions
