"""The report of one dataset, as a :class:`~crest.report._html.Page` plus figure makers (no I/O).

:func:`dataset_page` takes the dataset's frames (see :class:`ReportInputs`) and returns
the page and ``{png name: callable -> matplotlib figure}``; the pipeline renders the
figures, fills in their pixel sizes and writes everything.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ._html import Figure, Page, Section, Table, Text
from ._tables import base_wrench_table, error_summary, extra_case_columns, load_table, methods_of, rod_tables, tendon_table

METHOD_NAMES = {"fourier": "Fourier series", "dirac": "Sliding Dirac delta", "gaussian": "Gaussian"}


def method_name(m: str) -> str:
    return METHOD_NAMES.get(m, m)


@dataclass
class ReportInputs:
    """Everything a report can show; only ``kind`` and ``name`` are required.

    Frames use the contract's columns (``estimates``, ``shapes``, ``distribution``,
    ``calibration``, ``failures``, ``truth``, ``cases``, ``true_shapes``); ``fits`` is
    the fitted model curve per case and method (``case, method, s_mm, x_mm, y_mm, z_mm``).
    ``images`` maps case -> RGB array or image path and ``to_px`` maps base-frame mm to pixels.
    """

    kind: str
    name: str
    length_mm: float = float("nan")
    estimates: pd.DataFrame | None = None
    shapes: pd.DataFrame | None = None
    fits: pd.DataFrame | None = None
    distribution: pd.DataFrame | None = None
    calibration: pd.DataFrame | None = None
    failures: pd.DataFrame | None = None
    truth: pd.DataFrame | None = None
    cases: pd.DataFrame | None = None
    true_shapes: pd.DataFrame | None = None
    images: dict = field(default_factory=dict)
    to_px: object = None
    provenance: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


def _group_labels(df: pd.DataFrame, methods, extras, magnitude: str = "Magnitude (N)") -> tuple[dict, dict]:
    """(labels, pm) for a result table with the dissertation's grouped headers (``magnitude``: the
    header of the magnitude columns, e.g. the base force of Tables 3.2/3.3 or a load's own)."""
    labels, pm = {"case": (None, "case"), "load": (None, "load")}, {}
    for x in extras:
        labels[x] = (None, x)
    for c in df.columns:
        for m in methods:
            std = c.replace(f"_{m}_", f"_{m}_std_")
            if std != c and std in df.columns:
                pm[c] = std
    for c in df.columns:
        if c in labels or c in pm.values():
            continue
        parts = c.split("_")
        head, who = parts[0], parts[1] if len(parts) > 1 else ""
        name = "ground truth" if who == "true" else method_name(who)
        if head == "rms":
            labels[c] = ("RMS shape error (mm)", name)
        elif head.startswith("s"):
            k = head[1:]
            labels[c] = (f"Arc-length location{(' ' + k) if k else ''} (mm)", name)
        elif head == "magnitude":
            labels[c] = (magnitude, name)
    return labels, pm


BASE_FORCE = "Base force |n0| (N)"
LOAD_MAGNITUDE = "Load magnitude (N)"
_WRENCH_CAPTION = {
    "rod-image": "Base wrench (the load = 0 row): the force n(0) and moment m(0) the loads put on the clamp, in the base frame "
                 "(z along the base tangent, x in the image plane) -- what a 6-axis sensor at the clamp reads (its reaction is the negative); "
                 "± one standard deviation",
    "tendon-tracker": "Base wrench of the estimated loads (the load = 0 row): their resultant and their moment about the base, base frame; "
                      "the robot's own weight and the tendons' pull, which a sensor at the clamp also feels, are not included; "
                      "± one standard deviation",
}


def base_wrench_block(est, truth, cases, kind) -> Table:
    """The table of every case's base force and moment (:func:`~._tables.base_wrench_table`)."""
    tab = base_wrench_table(est, truth, cases)
    tab["method"] = tab["method"].map(method_name)
    if kind == "tendon-tracker":  # the loads' part of the backbone's n(0), m(0) (gravity and tendons left out)
        (f, nf), (m, nm) = ("Base force of the loads (N)", "|F|"), ("Base moment of the loads (N mm)", "|M|")
    else:
        (f, nf), (m, nm) = (BASE_FORCE, "|n0|"), ("Base moment |m0| (N mm)", "|m0|")
    labels = {"case": (None, "case"), "method": (None, "method"), "magnitude_true_N": (f, "ground truth"), "magnitude_N": (f, nf),
              "fx_N": (f, "x"), "fy_N": (f, "y"), "fz_N": (f, "z"), "moment_Nmm": (m, nm), "mx_Nmm": (m, "x"), "my_Nmm": (m, "y"), "mz_Nmm": (m, "z")}
    caption = _WRENCH_CAPTION.get(kind, _WRENCH_CAPTION["rod-image"])
    if tab["moment_Nmm"].isna().all():
        caption += ". This estimates.parquet carries no base moment (written before contract 2): run crest estimate again"
    digits = {c: 1 for c in ("moment_Nmm", "mx_Nmm", "my_Nmm", "mz_Nmm")}
    return Table("base_wrench", tab, caption, labels, {"magnitude_N": "magnitude_std_N"}, digits, links={"case": "case-"})


def truth_beside(df: pd.DataFrame) -> pd.DataFrame:
    """A per-load table's columns grouped by quantity, ground truth first in each group:
    ``..., load, s_true, s_<m>..., magnitude_true, magnitude_<m>..., rms_<m>...`` (the header
    groups of :func:`_group_labels` join consecutive columns only)."""
    cols = list(df.columns)
    quantity = [c for c in cols if c.startswith(("s_", "magnitude_", "rms_"))]
    lead = [c for c in cols if c not in quantity]
    key = {"s": 0, "magnitude": 1, "rms": 2}
    ordered = sorted(quantity, key=lambda c: (key[c.split("_")[0]], "_true_" not in c and not c.endswith("_true_N")))
    return df[lead + ordered]


def digits_for(df: pd.DataFrame) -> dict:
    """Decimals per column: 0.1 mm for locations, 1 um for RMS, 1 mN for forces."""
    out = {}
    for c in df.columns:
        if c.endswith("_mm") and not c.startswith("rms"):
            out[c] = 1
    return out


def _curves(frame, case, cols=("s_mm", "x_mm", "y_mm", "z_mm")):
    """{method: (M, 4)} of a per-method long frame for one case (or {} if none)."""
    if frame is None or not len(frame):
        return {}
    g = frame[frame["case"].astype(str) == case]
    out = {}
    for m, gm in g.groupby("method", sort=False):
        out[str(m)] = gm.sort_values(cols[0])[list(cols)].to_numpy(float)
    return out


def with_method(frame: pd.DataFrame | None, estimates: pd.DataFrame | None):
    """``frame`` with a ``method`` column: a stage run writes one method, so per-case curves
    (fits, distribution) without one take their case's method from ``estimates``."""
    if frame is None or "method" in frame.columns or estimates is None or not len(estimates):
        return frame
    by_case = estimates.drop_duplicates("case").set_index(estimates.drop_duplicates("case")["case"].astype(str))["method"]
    return frame.assign(method=frame["case"].astype(str).map(by_case)).dropna(subset=["method"])


def dataset_page(inp: ReportInputs) -> tuple[Page, dict]:
    est = inp.estimates
    inp.fits = with_method(inp.fits, est)
    inp.distribution = with_method(inp.distribution, est)
    page = Page(title=f"crest report: {inp.name}", provenance=inp.provenance)
    figures = {}
    page.intro.append(Text(f"Dataset {inp.name!s} (kind {inp.kind}). Tables below are also written as CSV files beside this page."))
    for n in inp.notes:
        page.intro.append(n if isinstance(n, Text) else Text(str(n), "note"))
    extras = extra_case_columns(inp.cases)
    results = Section("Results", id="results")
    if est is not None and len(est):
        methods = methods_of(est)
        has_truth = inp.truth is not None and len(inp.truth)
        if inp.kind == "rod-image":
            tabs = rod_tables(est, inp.truth, inp.cases)
            for key, title, ref in (("single", "Single-load cases", "Table 3.2"), ("multi", "Multi-load cases", "Table 3.3")):
                if key in tabs:
                    labels, pm = _group_labels(tabs[key], methods, extras, BASE_FORCE)
                    results.blocks.append(Table(f"{key}_load", tabs[key], f"{title} (layout of the dissertation's {ref}; ± one standard deviation). "
                                                "The magnitude is the base force |n0|, the resultant of the loads at the clamp, as in the dissertation; "
                                                "every load's own magnitude is in the table of every load below", labels, pm, digits_for(tabs[key]), links={"case": "case-"}))
            tab = truth_beside(load_table(est, inp.truth, inp.cases))
            labels, pm = _group_labels(tab, methods, extras, LOAD_MAGNITUDE)
            results.blocks.append(Table("loads", tab, "Every estimated load: arc-length location and its own magnitude (± one standard deviation), beside the truth", labels, pm, digits_for(tab), links={"case": "case-"}))
            subsets = {k: tabs[k]["case"] for k in tabs}
            base_force = True
        else:
            tab = truth_beside(tendon_table(est, inp.truth, inp.cases))
            labels, pm = _group_labels(tab, methods, extras, LOAD_MAGNITUDE)
            results.blocks.append(Table("loads", tab, "Estimated loads (layout of the dissertation's Tables 4.2-4.4; ± one standard deviation)", labels, pm, digits_for(tab), links={"case": "case-"}))
            subsets = {"all": None}
            base_force = False
        results.blocks.append(base_wrench_block(est, inp.truth, inp.cases, inp.kind))
        if has_truth:
            rows = []
            for key, sub in subsets.items():
                s = error_summary(est, inp.truth, base_force=base_force, cases_subset=sub)
                s.insert(0, "cases_set", {"single": "single-load", "multi": "multi-load"}.get(key, key))
                rows.append(s)
            summ = pd.concat(rows, ignore_index=True)
            summ["method"] = summ["method"].map(method_name)
            mag = "base-force magnitude" if base_force else "load magnitude"
            results.blocks.append(Table("summary", summ, f"Mean absolute errors (location over all loads; {mag}), as quoted in the dissertation's text", {
                "cases_set": (None, "cases"), "method": (None, "method"), "cases": (None, "n"),
                "location_error_mm": ("Mean error", "location (mm)"), "magnitude_error_N": ("Mean error", "magnitude (N)"),
                "rms_mm": ("Mean error", "RMS shape (mm)"), "unmatched_loads": (None, "loads not found")}))
        else:
            results.blocks.append(Text("No truth.csv: estimates are listed without ground truth.", "note"))
        bad = est.groupby(["case", "method"], sort=False)["converged"].all()
        bad = bad[~bad]
        if len(bad):
            results.blocks.append(Text("Not converged (the estimate did not reach the noise level): " + ", ".join(f"{c} ({m})" for c, m in bad.index), "warn"))
    else:
        results.blocks.append(Text("No estimates: every case failed (see Failures).", "warn"))
    page.sections.append(results)

    if inp.calibration is not None and len(inp.calibration):
        cal = inp.calibration.copy()
        page.sections.append(Section("Calibration", [Table("calibration", cal, "crest calibrate (± one standard deviation)", pm={"value": "std"} if "std" in cal else {}, digits={"value": 4, "std": 4})], id="calibration"))

    fails = inp.failures
    fsec = Section("Failures", id="failures")
    if fails is not None and len(fails):
        fsec.blocks.append(Text(f"{len(fails)} case(s) could not be processed; the other cases are reported above.", "warn"))
        fsec.blocks.append(Table("failures", fails[["case", "stage", "reason"]].astype(str).reset_index(drop=True), "Failures (failures.parquet)"))
    else:
        fsec.blocks.append(Text("No failures."))
    page.sections.append(fsec)

    if est is not None and len(est):
        fig_sec = Section("Cases", id="cases")
        fig_sec.blocks.append(Text(
            "Per case, in the style of the dissertation's Fig. 3.7: the extracted points, the fitted model curve of each method, "
            "the estimated loads (arrows for point and Gaussian loads, drawn at their arc length, labelled with the magnitude; "
            "the force distribution as thin lines for Fourier) and the true load locations (X) where truth.csv exists. "
            "Arrow lengths and distribution lines are scaled for visibility and not comparable between methods."))
        for case in dict.fromkeys(est["case"].astype(str)):
            fname = f"case-{case}.png"
            figures[fname] = case_figure_maker(inp, case)
            fig_sec.blocks.append(Figure(fname, f"{case}: {figure_contents(inp, case)}", id=f"case-{case}"))
        page.sections.append(fig_sec)
    return page, figures


def figure_contents(inp: ReportInputs, case: str) -> str:
    """What a case figure shows, for its caption (only what the intermediates provide)."""
    has = lambda f: f is not None and len(f) and (f["case"].astype(str) == case).any()  # noqa: E731
    parts = ["markers" if inp.kind == "tendon-tracker" else "extracted points"] if has(inp.shapes) else []
    if has(inp.fits):
        parts.append("fitted model")
    parts.append("estimated loads")
    if has(inp.true_shapes):
        parts.append("true shape")
    if has(inp.truth):
        parts.append("true load locations")
    return ", ".join(parts)


def case_figure_maker(inp: ReportInputs, case: str):
    from ._figures import rod_case_figure, tracker_case_figure

    def make():
        est = inp.estimates
        e = est[(est["case"].astype(str) == case) & (est["load"] > 0)]
        loads = {str(m): g for m, g in e.groupby("method", sort=False)}
        pts = None
        if inp.shapes is not None and len(inp.shapes):
            sh = inp.shapes[inp.shapes["case"].astype(str) == case].sort_values("point")
            pts = sh[["x_mm", "y_mm", "z_mm"]].to_numpy(float)
        fits = _curves(with_method(inp.fits, est), case)
        truth = None
        if inp.truth is not None and len(inp.truth):
            truth = inp.truth[(inp.truth["case"].astype(str) == case) & (inp.truth["load"] > 0)]
        ts = None
        if inp.true_shapes is not None and len(inp.true_shapes):
            g = inp.true_shapes[inp.true_shapes["case"].astype(str) == case].sort_values("s_mm")
            ts = g[["s_mm", "x_mm", "y_mm", "z_mm"]].to_numpy(float) if len(g) else None
        if inp.kind == "rod-image":
            dist = _curves(with_method(inp.distribution, est), case, ("s_mm", "fx_N_per_mm", "fy_N_per_mm", "fz_N_per_mm"))
            img = inp.images.get(case)
            if img is not None and not isinstance(img, np.ndarray):  # a path: decoded only now
                import cv2

                img = cv2.imread(str(img), cv2.IMREAD_COLOR)
                img = None if img is None else img[:, :, ::-1]
            return rod_case_figure(case, length_mm=inp.length_mm, points=pts, fits=fits, loads=loads, distributions=dist, truth=truth, true_shape=ts, image=img, to_px=inp.to_px if img is not None else None)
        return tracker_case_figure(case, length_mm=inp.length_mm, points=pts, fits=fits, loads=loads, truth=truth, true_shape=ts)

    return make
