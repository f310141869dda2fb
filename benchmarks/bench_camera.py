"""Real-camera benchmark (issue 14): load errors through tilted, distorted cameras, calibrated from
simulated chessboards (10 views and the plane board), against the frontal distortion-free camera.

Tilt 0/3/6/10 deg (split 0.6/0.8 between the camera's row and column axes) times k1 in
{-0.15, 0, +0.1}, both rods of the dissertation's bench (Table 3.2/3.3 loads), dirac estimates.
Prints one markdown row per camera: mean location and relative magnitude errors, how often the
1-sigma interval covers the truth, true loads without an accepted estimate (refused), failure rows,
images with a segmentation warning, reprojection
RMS, calibration and segmentation time.  ``--uncalibrated``: the same cameras on contract-1
datasets (``mm_per_px`` the local scale at the base), i.e. crest before issue 14.

    python benchmarks/bench_camera.py [--cases single-01,single-07,double-02:single-12,single-16,double-04]
                                      [--tilts 0,3,6,10] [--k1=-0.15,0,0.1] [--seeds 0-2] [--supersample 9]
                                      [--out DIR] [--uncalibrated]

Every camera renders the rod from ``--supersample`` x ``--supersample`` sub-samples per pixel
(default 9; 3 quantises its edges to 1/3 px: see crest.benches.camera).
"""

from __future__ import annotations

import argparse
import platform
import tempfile
from pathlib import Path

from crest.benches.camera import SUPERSAMPLE, run_bench


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="single-01,single-07,double-02:single-12,single-16,double-04", help="200 mm cases : 300 mm cases")
    ap.add_argument("--tilts", default="0,3,6,10")
    ap.add_argument("--k1", default="-0.15,0,0.1")
    ap.add_argument("--views", type=int, default=10)
    ap.add_argument("--seeds", default="0", help="noise seeds, e.g. 0,1,2 or 0-5")
    ap.add_argument("--supersample", type=int, default=SUPERSAMPLE, help="rod sub-samples per pixel each way (crest simulate's default: 3)")
    ap.add_argument("--out", type=Path, default=None, help="keep the datasets here (default: a temporary folder)")
    ap.add_argument("--uncalibrated", action="store_true", help="the same cameras on contract-1 datasets (mm_per_px at the base): crest before issue 14, and its warnings")
    a = ap.parse_args()
    c200, c300 = (p.split(",") if p else [] for p in a.cases.split(":"))
    cases = {L: c for L, c in ((200, c200), (300, c300)) if c}
    conds = [(float(t), float(k)) for t in a.tilts.split(",") for k in a.k1.split(",")]
    seeds = [s for part in a.seeds.split(",") for s in (range(int(part.split("-")[0]), int(part.split("-")[1]) + 1) if "-" in part else [int(part)])]
    with tempfile.TemporaryDirectory() as tmp:
        root = a.out or Path(tmp)
        table = run_bench(root, cases, conds, seeds=seeds, views=a.views, supersample=a.supersample, calibration=not a.uncalibrated, frontal=not a.uncalibrated, log=lambda m: print(m, flush=True))
    print(f"\n{platform.processor() or platform.machine()}, {platform.python_version()}; cases {cases}; seeds {seeds}; supersample {a.supersample}\n")
    cols = ["camera", "loads", "refused", "failure_rows", "s_err_mm", "F_err_pct", "s_cover_pct", "F_cover_pct", "warned", "reproj_px", "plane_px", "t_calibrate_s", "t_segment_ms"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for _, r in table.iterrows():
        print("| " + " | ".join(f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")


if __name__ == "__main__":
    main()
