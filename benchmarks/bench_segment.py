"""Benchmark of ``crest segment``: median wall time per 1920x1080 image.

    /tmp/venv/bin/python benchmarks/bench_segment.py [--cases 8] [--repeat 3] [--keep DIR]

Renders a small dataset with ``crest simulate`` (PNG and JPEG 90), then times,
per image: decoding alone, the segmentation core alone (threshold, tracker,
sub-pixel sections, tip, arc length) and both together, and the whole stage
(``crest.pipeline.segment.segment``: decode, segment, QA overlay, Parquet) per
image.  Prints a markdown table.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def _loads(n):
    rows = ["case,load,s_mm,fx_N,fy_N", "c00,0,,0,0"]
    rng = np.random.default_rng(0)
    for i in range(1, n):
        rows.append(f"c{i:02d},1,{rng.uniform(60, 190):.1f},{rng.uniform(-1.2, 1.2):.3f},0")
    return "\n".join(rows) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--keep", type=Path, default=None, help="reuse/keep the rendered datasets here")
    args = ap.parse_args()

    import cv2

    from crest.pipeline.segment import read_image, segment, segment_case
    from crest.schemas import load_config
    from crest.synth import RenderOptions

    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from _support.rod_images import make_dataset

    root = args.keep or Path(tempfile.mkdtemp(prefix="bench_segment."))
    rows = []
    for name, opts in [("PNG", RenderOptions()), ("JPEG q90", RenderOptions(jpeg_quality=90))]:
        ds = root / name.replace(" ", "_") / "ds"
        if not (ds / "images").is_dir():
            ds = make_dataset(ds.parent, opts, loads=_loads(args.cases))
        cfg = load_config(ds / "crest.toml")
        paths = sorted((ds / "images").iterdir())
        t_dec, t_seg, t_both = [], [], []
        for _ in range(args.repeat):
            for p in paths:
                t0 = time.perf_counter()
                img = read_image(p)
                t1 = time.perf_counter()
                segment_case(img, cfg)
                t2 = time.perf_counter()
                t_dec.append(t1 - t0)
                t_seg.append(t2 - t1)
                t_both.append(t2 - t0)
        t_stage = []
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory() as out:
                t0 = time.perf_counter()
                segment(ds, out, log=lambda m: None)
                t_stage.append((time.perf_counter() - t0) / len(paths))
        ms = lambda v: f"{1e3 * float(np.median(v)):.1f}"  # noqa: E731
        rows.append((name, len(paths), ms(t_dec), ms(t_seg), ms(t_both), ms(t_stage)))
    print(f"cv2 {cv2.__version__}, {cv2.getNumThreads()} OpenCV threads; median per image, ms\n")
    print("| images | n | decode | segment core | decode + segment | whole stage (with overlay) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(map(str, r)) + " |")


if __name__ == "__main__":
    main()
