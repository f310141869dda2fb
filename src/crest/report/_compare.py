"""Published numbers beside crest's (``crest reproduce``): per-case tables and mean errors.

The virtual benches name their cases after the dissertation's tests
(``single-NN`` / ``double-NN`` for Tables 3.2 / 3.3, ``single-<plane>-NN`` /
``double-<plane>-NN`` for Tables 4.2 / 4.3, ``dof2-NN`` for Table 4.4);
:func:`test_number` recovers ``NN``.  Published values are in the tables' units
(cm in Tables 4.2-4.4) and converted to mm here.  ``d_*`` columns are crest minus
published.
"""

from __future__ import annotations

import re

import numpy as np
import pandas as pd

from ._published import published, quoted_mean
from ._tables import load_pairs, rod_tables

_NUM = re.compile(r"(\d+)$")


def test_number(case: str) -> int | None:
    m = _NUM.search(str(case))
    return int(m.group(1)) if m else None


def rod_comparison(table: str, estimates: pd.DataFrame, truth: pd.DataFrame, cases: pd.DataFrame | None = None) -> pd.DataFrame:
    """Table 3.2 (``table="3.2"``, cases ``single-NN``) or 3.3 (``"3.3"``, ``double-NN``) beside crest.

    ``estimates`` may hold both methods (and both rods: case ids are unique per rod,
    so pass each rod's frames with a ``rod_mm`` column, or one rod at a time).
    """
    pub = published("table_3_2" if table == "3.2" else "table_3_3")
    key = "single" if table == "3.2" else "multi"
    tabs = rod_tables(estimates, truth, cases)
    if key not in tabs:
        return pd.DataFrame()
    crest = tabs[key].copy()
    crest["test"] = crest["case"].map(test_number)
    conv = _converged(estimates)
    rows = []
    methods = ("fourier", "dirac")
    for rec in crest.to_dict("records"):
        p = pub[pub["test"] == rec["test"]]
        if p.empty:
            continue
        p = p.iloc[0]
        row = {"rod_mm": int(p["rod_mm"]), "test": int(rec["test"]), "case": rec["case"]}
        locs = [""] if table == "3.2" else ["1", "2"]
        for k in locs:
            row[f"s{k}_true_mm"] = rec.get(f"s{k}_true_mm", np.nan)
            for m in methods:
                pv = float(p[f"s{k}_{m}_mm"])
                cv = rec.get(f"s{k}_{m}_mm", np.nan)
                row[f"s{k}_{m}_published_mm"] = pv
                row[f"s{k}_{m}_crest_mm"] = cv
                row[f"s{k}_{m}_crest_std_mm"] = rec.get(f"s{k}_{m}_std_mm", np.nan)
                row[f"d_s{k}_{m}_mm"] = cv - pv
        row["magnitude_true_N"] = rec.get("magnitude_true_N", np.nan)
        for m in methods:
            pv = float(p[f"magnitude_{m}_N"])
            cv = rec.get(f"magnitude_{m}_N", np.nan)
            row[f"magnitude_{m}_published_N"] = pv
            row[f"magnitude_{m}_crest_N"] = cv
            row[f"magnitude_{m}_crest_std_N"] = rec.get(f"magnitude_{m}_std_N", np.nan)
            row[f"d_magnitude_{m}_N"] = cv - pv
        for m in methods:
            row[f"rms_{m}_published_mm"] = float(p[f"rms_{m}_mm"])
            row[f"rms_{m}_crest_mm"] = rec.get(f"rms_{m}_mm", np.nan)
        for m in methods:
            row[f"converged_{m}"] = conv.get((rec["case"], m), False)
        row["truth_matches_published"] = bool(
            np.allclose([row[f"s{k}_true_mm"] for k in locs], [float(p[f"s{k}_true_mm"]) for k in locs], atol=0.5)
            and abs(row["magnitude_true_N"] - float(p["magnitude_true_N"])) <= 0.01 + 1e-3 * float(p["magnitude_true_N"])
        )
        rows.append(row)
    return pd.DataFrame(rows).sort_values("test").reset_index(drop=True) if rows else pd.DataFrame()


def _converged(estimates) -> dict:
    """{(case, method): every row of the fit converged}."""
    g = estimates.assign(case=estimates["case"].astype(str)).groupby(["case", "method"])["converged"].all()
    return {k: bool(v) for k, v in g.items()}


def tendon_comparison(table: str, estimates: pd.DataFrame, truth: pd.DataFrame, cases: pd.DataFrame | None = None) -> pd.DataFrame:
    """Table 4.2, 4.3 or 4.4 beside crest: one row per (test, load); locations in mm."""
    pub = published({"4.2": "table_4_2", "4.3": "table_4_3", "4.4": "table_4_4"}[table])
    prefix = {"4.2": "single-", "4.3": "double-", "4.4": "dof2-"}[table]
    est = estimates[estimates["case"].astype(str).str.startswith(prefix)]
    if est.empty:
        return pd.DataFrame()
    pairs = load_pairs(est, truth)
    pairs = pairs[pairs["load"] > 0]
    methods = list(dict.fromkeys(pairs["method"]))
    conv = _converged(est)
    rows = []
    for case in dict.fromkeys(pairs["case"]):
        n = test_number(case)
        pc = pub[pub["test"] == n]
        for p in pc.to_dict("records"):
            q = pairs[(pairs["case"] == case) & (pairs["load"] == p["load"])]
            row = {"test": n, "case": case}
            for c in ("plane", "actuation_cm", "actuation_dof1_cm", "actuation_dof2_cm"):
                if c in p:
                    row[c] = p[c]
            row["load"] = int(p["load"])
            row["magnitude_true_N"] = float(q["magnitude_true_N"].iloc[0]) if len(q) else np.nan
            row["magnitude_published_N"] = float(p["magnitude_est_N"])
            for m in methods:
                qm = q[q["method"] == m]
                row[f"magnitude_{m}_crest_N"] = float(qm["magnitude_N"].iloc[0]) if len(qm) else np.nan
                row[f"magnitude_{m}_crest_std_N"] = float(qm["magnitude_std_N"].iloc[0]) if len(qm) else np.nan
                row[f"d_magnitude_{m}_N"] = row[f"magnitude_{m}_crest_N"] - row["magnitude_published_N"]
            row["s_true_mm"] = float(q["s_true_mm"].iloc[0]) if len(q) else np.nan
            row["s_published_mm"] = 10.0 * float(p["s_est_cm"])
            for m in methods:
                qm = q[q["method"] == m]
                row[f"s_{m}_crest_mm"] = float(qm["s_mm"].iloc[0]) if len(qm) else np.nan
                row[f"s_{m}_crest_std_mm"] = float(qm["s_std_mm"].iloc[0]) if len(qm) else np.nan
                row[f"d_s_{m}_mm"] = row[f"s_{m}_crest_mm"] - row["s_published_mm"]
            for m in methods:
                row[f"converged_{m}"] = conv.get((case, m), False)
            row["truth_matches_published"] = bool(
                abs(row["s_true_mm"] - 10.0 * float(p["s_true_cm"])) <= 0.5 and abs(row["magnitude_true_N"] - float(p["magnitude_true_N"])) <= 0.01
            )
            rows.append(row)
    return pd.DataFrame(rows)


def _mean_abs(x):
    x = pd.Series(x, dtype=float).dropna().abs()
    return float(x.mean()) if len(x) else np.nan


def mean_error_comparison(comparisons: dict) -> pd.DataFrame:
    """The text's quoted mean errors beside the same means recomputed from the printed
    table and crest's on the bench.  ``comparisons``: table id -> comparison frame."""
    rows = []
    for table, df in comparisons.items():
        if df is None or df.empty:
            continue
        if table in ("3.2", "3.3"):
            locs = [""] if table == "3.2" else ["1", "2"]
            pub = published("table_3_2" if table == "3.2" else "table_3_3")
            pub = pub[pub["test"].isin(df["test"])]
            for m in ("fourier", "dirac"):
                loc_pub = pd.concat([pub[f"s{k}_{m}_mm"] - pub[f"s{k}_true_mm"] for k in locs])
                loc_crest = pd.concat([df[f"s{k}_{m}_crest_mm"] - df[f"s{k}_true_mm"] for k in locs])
                mag_pub = pub[f"magnitude_{m}_N"] - pub["magnitude_true_N"]
                mag_crest = df[f"magnitude_{m}_crest_N"] - df["magnitude_true_N"]
                ok = df[f"converged_{m}"].to_numpy(bool)
                for q, unit, a, b, okq in (("location", "mm", loc_pub, loc_crest, np.tile(ok, len(locs))), ("magnitude", "N", mag_pub, mag_crest, ok)):
                    rows.append(_mean_row(table, m, q, unit, len(df), a, b, okq, int((~ok).sum())))
        else:
            pub = published({"4.2": "table_4_2", "4.3": "table_4_3", "4.4": "table_4_4"}[table])
            pub = pub[pub["test"].isin(df["test"])]
            for m in [c[len("magnitude_"):-len("_crest_N")] for c in df.columns if c.startswith("magnitude_") and c.endswith("_crest_N")]:
                loc_pub = 10.0 * (pub["s_est_cm"] - pub["s_true_cm"])
                mag_pub = pub["magnitude_est_N"] - pub["magnitude_true_N"]
                ok = df[f"converged_{m}"].to_numpy(bool)
                bad = int(df.loc[~ok, "test"].nunique())
                rows.append(_mean_row(table, m, "location", "mm", df["test"].nunique(), loc_pub, df[f"s_{m}_crest_mm"] - df["s_true_mm"], ok, bad))
                rows.append(_mean_row(table, m, "magnitude", "N", df["test"].nunique(), mag_pub, df[f"magnitude_{m}_crest_N"] - df["magnitude_true_N"], ok, bad))
    return pd.DataFrame(rows)


def _mean_row(table, method, quantity, unit, n, pub_err, crest_err, ok, not_converged):
    quoted = quoted_mean(table, method, quantity)
    crest_err = pd.Series(crest_err, dtype=float).reset_index(drop=True)
    crest = _mean_abs(crest_err)
    return {
        "table": table, "method": method, "quantity": f"{quantity} ({unit})", "tests": int(n),
        "quoted_in_text": quoted, "recomputed_from_table": _mean_abs(pub_err), "crest_on_bench": crest,
        "d_crest_minus_quoted": crest - quoted if np.isfinite(quoted) else np.nan,
        "crest_converged_only": _mean_abs(crest_err[np.asarray(ok, bool)]), "not_converged": int(not_converged),
    }
