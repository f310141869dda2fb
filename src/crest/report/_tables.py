"""Result tables in the layout of the dissertation (Tables 3.2, 3.3, 4.2-4.4), as DataFrames.

Inputs are the contract's frames: ``estimates`` (``estimates.parquet``), ``truth``
(``truth.csv``, optional) and ``cases`` (``cases.csv``, optional; its extra columns
are carried through).  Units are the files' (mm, N).

Conventions, as in section 3.2.2 of the dissertation:

* a rod case's *magnitude* is that of the resultant force at the base (the
  ``load = 0`` row): for one peg it equals the applied load (Table 3.2), for two
  it is the base force of Table 3.3; for Fourier it is the integral of the
  distribution over the whole rod;
* a *location* is the arc length of the load (Fourier: of a peak); estimated and
  true loads are paired by the assignment that minimises the total location
  difference, and listed in increasing true arc length;
* tendon cases (Tables 4.2-4.4) list every load with its own magnitude.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

#: cases.csv columns the contract gives a meaning to (not carried as "extra")
_CASE_KNOWN = ("case", "role", "n_loads")
METHOD_ORDER = ("fourier", "dirac", "gaussian")


def methods_of(estimates: pd.DataFrame) -> list[str]:
    """Methods present, in the dissertation's order (Fourier before Dirac), others after."""
    have = list(dict.fromkeys(estimates["method"].astype(str)))
    return [m for m in METHOD_ORDER if m in have] + [m for m in have if m not in METHOD_ORDER]


def extra_case_columns(cases: pd.DataFrame | None) -> list[str]:
    if cases is None:
        return []
    return [c for c in cases.columns if c not in _CASE_KNOWN]


def _pair(s_est: np.ndarray, s_true: np.ndarray):
    """Indices (i_est, i_true) pairing estimated with true loads by nearest arc length."""
    if len(s_est) == 0 or len(s_true) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    cost = np.abs(np.nan_to_num(s_est[:, None], nan=1e9) - np.nan_to_num(s_true[None, :], nan=1e9))
    return linear_sum_assignment(cost)


def load_pairs(estimates: pd.DataFrame, truth: pd.DataFrame | None) -> pd.DataFrame:
    """Every estimated load beside the true one it is paired with (long format).

    Columns: ``case, method, load`` (the true load's index, or the estimate's own
    when no truth), ``est_load``, ``s_true_mm, magnitude_true_N, s_mm, s_std_mm,
    magnitude_N, magnitude_std_N``.  Base-force rows (``load = 0``) are paired with
    truth ``load = 0``.  A true load nobody estimated appears with NaN estimates.
    """
    cols = ["case", "method", "load", "est_load", "s_true_mm", "magnitude_true_N", "s_mm", "s_std_mm", "magnitude_N", "magnitude_std_N"]
    rows = []
    tr = truth if truth is not None else pd.DataFrame(columns=["case", "load", "s_mm", "magnitude_N"])
    for (case, method), g in estimates.groupby(["case", "method"], sort=False):
        t = tr[tr["case"] == case]
        e0, t0 = g[g["load"] == 0], t[t["load"] == 0]
        if len(e0) or len(t0):
            rows.append({
                "case": case, "method": method, "load": 0, "est_load": 0 if len(e0) else np.nan,
                "s_true_mm": np.nan, "magnitude_true_N": float(t0["magnitude_N"].iloc[0]) if len(t0) else np.nan,
                "s_mm": np.nan, "s_std_mm": np.nan,
                "magnitude_N": float(e0["magnitude_N"].iloc[0]) if len(e0) else np.nan,
                "magnitude_std_N": float(e0["magnitude_std_N"].iloc[0]) if len(e0) else np.nan,
            })
        e, t = g[g["load"] > 0].reset_index(drop=True), t[t["load"] > 0].sort_values("s_mm").reset_index(drop=True)
        ie, it = _pair(e["s_mm"].to_numpy(float), t["s_mm"].to_numpy(float))
        paired_e, paired_t = dict(zip(it, ie)), set(it)
        for j in range(len(t)):
            r = e.iloc[paired_e[j]] if j in paired_t else None
            rows.append({
                "case": case, "method": method, "load": int(t["load"].iloc[j]), "est_load": int(r["load"]) if r is not None else np.nan,
                "s_true_mm": float(t["s_mm"].iloc[j]), "magnitude_true_N": float(t["magnitude_N"].iloc[j]),
                **({k: float(r[k]) for k in ("s_mm", "s_std_mm", "magnitude_N", "magnitude_std_N")} if r is not None else dict.fromkeys(("s_mm", "s_std_mm", "magnitude_N", "magnitude_std_N"), np.nan)),
            })
        extra = sorted(set(range(len(e))) - set(ie), key=lambda i: e["s_mm"].iloc[i])
        for k, i in enumerate(extra):  # estimated loads with no true partner
            r = e.iloc[i]
            rows.append({
                "case": case, "method": method, "load": (len(t) + 1 + k) if len(t) else int(r["load"]), "est_load": int(r["load"]),
                "s_true_mm": np.nan, "magnitude_true_N": np.nan,
                **{k2: float(r[k2]) for k2 in ("s_mm", "s_std_mm", "magnitude_N", "magnitude_std_N")},
            })
    out = pd.DataFrame(rows, columns=cols)
    out["case"] = out["case"].astype(str)
    return out


def _case_meta(estimates, cases, truth):
    """Per case: n_loads (true if known, else the most any method estimated) and cases.csv extras."""
    order = list(dict.fromkeys(estimates["case"].astype(str)))
    if cases is not None and len(cases):
        known = [c for c in cases["case"].astype(str) if c in set(order)]
        order = known + [c for c in order if c not in set(known)]
    n = {}
    for c in order:
        t = truth[(truth["case"] == c) & (truth["load"] > 0)] if truth is not None else None
        if t is not None and len(t):
            n[c] = len(t)
        else:
            e = estimates[(estimates["case"] == c) & (estimates["load"] > 0)]
            n[c] = int(e.groupby("method")["load"].count().max()) if len(e) else 0
    meta = pd.DataFrame({"case": order, "n_loads": [n[c] for c in order]})
    extras = extra_case_columns(cases)
    if extras:
        meta = meta.merge(cases[["case", *extras]].astype({"case": str}).drop_duplicates("case"), on="case", how="left")
    return meta, extras


def _rms(estimates):
    return estimates.groupby(["case", "method"], sort=False)["rms_mm"].first()


def rod_tables(estimates: pd.DataFrame, truth: pd.DataFrame | None = None, cases: pd.DataFrame | None = None) -> dict[str, pd.DataFrame]:
    """Tables 3.2 (``single``: one load per case) and 3.3 (``multi``: two or more).

    One row per case; per method ``rms_<m>_mm``, location(s) ``s<k>_<m>_mm`` with
    ``s<k>_<m>_std_mm`` and base-force magnitude ``magnitude_<m>_N`` with
    ``magnitude_<m>_std_N``; truth as ``s<k>_true_mm``, ``magnitude_true_N``.
    (For one load the ``k`` is dropped: ``s_<m>_mm``.)
    """
    methods = methods_of(estimates)
    meta, extras = _case_meta(estimates, cases, truth)
    pairs = load_pairs(estimates, truth)
    rms = _rms(estimates)
    out = {}
    for name, sel in (("single", meta["n_loads"] <= 1), ("multi", meta["n_loads"] >= 2)):
        m = meta[sel]
        if m.empty:
            continue
        K = int(m["n_loads"].max())
        rows = []
        for rec in m.to_dict("records"):
            c = rec["case"]
            row = {"case": c, **{x: rec[x] for x in extras}}
            for meth in methods:
                row[f"rms_{meth}_mm"] = float(rms.get((c, meth), np.nan))
            pc = pairs[pairs["case"] == c]
            for k in range(1, K + 1):
                tag = "" if K == 1 else str(k)
                pk = pc[(pc["load"] > 0)]
                true_s = pk.drop_duplicates("load").sort_values("s_true_mm")["s_true_mm"].to_numpy()
                row[f"s{tag}_true_mm"] = float(true_s[k - 1]) if k <= len(true_s) else np.nan
                for meth in methods:
                    pm = pk[pk["method"] == meth].reset_index(drop=True)
                    if truth is None or not len(true_s):
                        pm = pm.sort_values("s_mm").reset_index(drop=True)
                    else:
                        pm = pm.assign(_o=pm["s_true_mm"].fillna(np.inf)).sort_values(["_o", "s_mm"]).reset_index(drop=True)
                    row[f"s{tag}_{meth}_mm"] = float(pm["s_mm"].iloc[k - 1]) if k <= len(pm) else np.nan
                    row[f"s{tag}_{meth}_std_mm"] = float(pm["s_std_mm"].iloc[k - 1]) if k <= len(pm) else np.nan
            p0 = pc[pc["load"] == 0]
            row["magnitude_true_N"] = float(p0["magnitude_true_N"].iloc[0]) if len(p0) else np.nan
            for meth in methods:
                q = p0[p0["method"] == meth]
                row[f"magnitude_{meth}_N"] = float(q["magnitude_N"].iloc[0]) if len(q) else np.nan
                row[f"magnitude_{meth}_std_N"] = float(q["magnitude_std_N"].iloc[0]) if len(q) else np.nan
            rows.append(row)
        out[name] = pd.DataFrame(rows)
    return out


def tendon_table(estimates: pd.DataFrame, truth: pd.DataFrame | None = None, cases: pd.DataFrame | None = None) -> pd.DataFrame:
    """Tables 4.2-4.4: one row per (case, load) with the cases.csv columns (e.g. actuation).

    Per method ``magnitude_<m>_N`` (+ ``_std``), ``s_<m>_mm`` (+ ``_std``) and the
    case's ``rms_<m>_mm``; truth as ``magnitude_true_N``, ``s_true_mm``.  Any kind: for
    rods it is the list of every individual load (:func:`load_table`), which the Tables
    3.2/3.3 layout leaves out (it shows the base force).
    """
    methods = methods_of(estimates)
    meta, extras = _case_meta(estimates, cases, truth)
    pairs = load_pairs(estimates, truth)
    pairs = pairs[pairs["load"] > 0]
    rms = _rms(estimates)
    rows = []
    for rec in meta.to_dict("records"):
        c = rec["case"]
        pc = pairs[pairs["case"] == c]
        for load in sorted(pc["load"].unique()):
            pl = pc[pc["load"] == load]
            row = {"case": c, **{x: rec[x] for x in extras}, "load": int(load)}
            row["magnitude_true_N"] = float(pl["magnitude_true_N"].iloc[0])
            row["s_true_mm"] = float(pl["s_true_mm"].iloc[0])
            for meth in methods:
                q = pl[pl["method"] == meth]
                for col in ("magnitude", "s"):
                    unit = "N" if col == "magnitude" else "mm"
                    row[f"{col}_{meth}_{unit}"] = float(q[f"{col}_{unit}"].iloc[0]) if len(q) else np.nan
                    row[f"{col}_{meth}_std_{unit}"] = float(q[f"{col}_std_{unit}"].iloc[0]) if len(q) else np.nan
                row[f"rms_{meth}_mm"] = float(rms.get((c, meth), np.nan))
            rows.append(row)
    return pd.DataFrame(rows)


def error_summary(estimates: pd.DataFrame, truth: pd.DataFrame, *, base_force: bool, cases_subset=None) -> pd.DataFrame:
    """Mean absolute errors per method, as the dissertation's text quotes them.

    ``location_error_mm``: mean over all paired loads of |s - s_true|;
    ``magnitude_error_N``: mean over cases of the base-force error (``base_force``,
    rods) or over loads of each load's magnitude error (tendon robots);
    ``rms_mm``: mean RMS shape error.  ``cases_subset`` restricts the cases.
    """
    pairs = load_pairs(estimates, truth)
    est = estimates
    if cases_subset is not None:
        keep = set(map(str, cases_subset))
        pairs = pairs[pairs["case"].isin(keep)]
        est = estimates[estimates["case"].astype(str).isin(keep)]
    rms = _rms(est)
    rows = []
    for meth in methods_of(est):
        p = pairs[pairs["method"] == meth]
        pl = p[p["load"] > 0].dropna(subset=["s_true_mm"])
        pm = p[p["load"] == 0] if base_force else pl
        pm = pm.dropna(subset=["magnitude_true_N"])
        loc = (pl["s_mm"] - pl["s_true_mm"]).abs()
        mag = (pm["magnitude_N"] - pm["magnitude_true_N"]).abs()
        rows.append({
            "method": meth, "cases": int(p["case"].nunique()),
            "location_error_mm": float(loc.mean()) if loc.notna().any() else np.nan,
            "magnitude_error_N": float(mag.mean()) if mag.notna().any() else np.nan,
            "rms_mm": float(rms.xs(meth, level="method").mean()) if len(rms) else np.nan,
            "unmatched_loads": int(loc.isna().sum()),
        })
    return pd.DataFrame(rows)


#: every individual load of every case, any kind (the layout of Tables 4.2-4.4)
load_table = tendon_table

WRENCH_COLUMNS = ("fx_N", "fy_N", "fz_N", "mx_Nmm", "my_Nmm", "mz_Nmm")


def base_wrench_table(estimates: pd.DataFrame, truth: pd.DataFrame | None = None, cases: pd.DataFrame | None = None) -> pd.DataFrame:
    """One row per (case, method): the ``load = 0`` row, the base force and (contract 2) moment.

    Columns ``case, method, magnitude_N`` (+ ``magnitude_std_N``), ``fx_N, fy_N, fz_N``,
    ``moment_Nmm`` (the moment's norm), ``mx_Nmm, my_Nmm, mz_Nmm`` and ``magnitude_true_N``
    (truth ``load = 0``; NaN without).  An estimates file written before contract 2 has no
    moment columns: they are NaN.
    """
    meta, _ = _case_meta(estimates, cases, truth)
    e0 = estimates[estimates["load"] == 0].copy()
    e0["case"] = e0["case"].astype(str)
    for c in WRENCH_COLUMNS:
        if c not in e0:
            e0[c] = np.nan
    e0["moment_Nmm"] = np.sqrt((e0[["mx_Nmm", "my_Nmm", "mz_Nmm"]].to_numpy(float) ** 2).sum(axis=1))
    t0 = {}
    if truth is not None and len(truth):
        t = truth[truth["load"] == 0]
        t0 = dict(zip(t["case"].astype(str), t["magnitude_N"].astype(float)))
    order = {c: i for i, c in enumerate(meta["case"])}
    meth = {m: i for i, m in enumerate(methods_of(estimates))}
    e0 = e0.assign(_c=e0["case"].map(order), _m=e0["method"].astype(str).map(meth)).sort_values(["_c", "_m"], kind="stable")
    out = pd.DataFrame({
        "case": e0["case"].to_numpy(), "method": e0["method"].astype(str).to_numpy(),
        "magnitude_true_N": [t0.get(c, np.nan) for c in e0["case"]],
        "magnitude_N": e0["magnitude_N"].to_numpy(float), "magnitude_std_N": e0["magnitude_std_N"].to_numpy(float),
        **{c: e0[c].to_numpy(float) for c in ("fx_N", "fy_N", "fz_N")},
        "moment_Nmm": e0["moment_Nmm"].to_numpy(float),
        **{c: e0[c].to_numpy(float) for c in ("mx_Nmm", "my_Nmm", "mz_Nmm")},
    })
    return out
