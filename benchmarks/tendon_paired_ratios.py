"""Paired ratios of mean tendon load errors with 95 % bootstrap intervals over noise seeds.

Reads the per-fit rows that ``bench_tendon.py --load-layouts ... --rows-csv ROWS.csv`` (or
``diag_tendon_marker0.py``) appends, pairs every fit with the reference's fit of the same
robot, seed and case, and prints per robot and number of loads the ratio of the mean
magnitude / location errors to the reference's, with a percentile interval from resampling
the seeds with replacement (a seed keeps all of its cases in every layout: the cases of one
seed share its calibrated density).

    python benchmarks/tendon_paired_ratios.py --ref base1 ROWS.csv [ROWS.csv ...] [--col layout]
"""

from __future__ import annotations

import argparse

import numpy as np
import pandas as pd


def paired_ratio(a: pd.Series, r: pd.Series, seeds, *, draws: int = 4000, seed: int = 0):
    """``(ratio, lo, hi)``: sum(a) / sum(r) and its 95 % bootstrap interval over ``seeds``;
    ``a``, ``r`` indexed by ``(seed, case)``, the same index."""
    sa = a.groupby(level=0).sum().reindex(seeds).to_numpy()
    sr = r.groupby(level=0).sum().reindex(seeds).to_numpy()
    w = np.random.default_rng(seed).multinomial(len(seeds), np.full(len(seeds), 1 / len(seeds)), size=draws)
    lo, hi = np.percentile((w @ sa) / (w @ sr), [2.5, 97.5])
    return sa.sum() / sr.sum(), lo, hi


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rows", nargs="+")
    ap.add_argument("--ref", required=True, help="the reference layout (or variant)")
    ap.add_argument("--col", default="layout", help="the column that names the layouts (diag_tendon_marker0.py: variant)")
    args = ap.parse_args()
    d = pd.concat([pd.read_csv(f) for f in args.rows])
    if "robot" not in d:
        d["robot"] = ""
    d = d.drop_duplicates(["robot", args.col, "seed", "case"])
    print(f"| robot | loads | {args.col} | fits (seeds) | mean magnitude error [N] | ratio to {args.ref} [95 % CI] | mean location error [cm] | ratio [95 % CI] |")
    print("|---|---|---|---|---|---|---|---|")
    for (robot, K), dk in d.groupby(["robot", "K"], sort=False):
        ref = dk[dk[args.col] == args.ref].set_index(["seed", "case"])
        for lay in [v for v in dk[args.col].unique() if v != args.ref]:
            a = dk[dk[args.col] == lay].set_index(["seed", "case"])
            idx = a.index.intersection(ref.index)
            a, r = a.loc[idx], ref.loc[idx]
            seeds = np.array(sorted(idx.get_level_values(0).unique()))
            cells = []
            for m in ("mag_err", "loc_err_cm"):
                q, lo, hi = paired_ratio(a[m], r[m], seeds)
                cells.append(f"{a[m].mean():.4f} vs {r[m].mean():.4f} | {q:.2f}× [{lo:.2f}, {hi:.2f}]")
            print(f"| {robot} | {K} | {lay} | {len(idx)} ({len(seeds)}) | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
