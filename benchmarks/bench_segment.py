"""Benchmark of ``crest segment``: median wall time per 1920x1080 image.

    /tmp/venv/bin/python benchmarks/bench_segment.py [--cases 8] [--repeat 3] [--keep DIR]
    /tmp/venv/bin/python benchmarks/bench_segment.py --accuracy [--keep DIR]

Renders a small dataset with ``crest simulate`` (PNG and JPEG 90), then times,
per image: decoding alone, the segmentation core alone (threshold, tracker,
sub-pixel sections, tip, arc length) and both together, and the whole stage
(``crest.pipeline.segment.segment``: decode, segment, QA overlay, cache,
Parquet) per image, serial and with 2 worker processes.  Prints a markdown table.

``--accuracy`` instead renders the issue's conditions (clean, noise 8, JPEG 60,
blur 2 px, light gradient, glare gaps, distractor, four directions) and prints
the distance of the points to the true centreline, the length and tip errors.
"""

from __future__ import annotations

import argparse
import os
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


def accuracy_table(root: Path):
    import dataclasses

    import cv2

    from crest.pipeline.segment import segment_case
    from crest.schemas import base_from_pixel, load_config
    from crest.synth import RenderOptions

    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from _support.rod_images import LOADS_150, accuracy, make_dataset, true_centreline

    d = RenderOptions()
    conds = [
        ("clean (noise 0, even light)", RenderOptions(noise=0.0, light_gradient=0.0), {}),
        ("clean, 8x8 supersampled rod edges", RenderOptions(noise=0.0, light_gradient=0.0, supersample=8), {}),
        ("default (noise 3, gradient 0.35)", d, {}),
        ("noise sigma 8", dataclasses.replace(d, noise=8.0), {}),
        ("JPEG quality 60", dataclasses.replace(d, jpeg_quality=60), {}),
        ("blur sigma 2 px", dataclasses.replace(d, blur_px=2.0), {}),
        ("light gradient 1.2", dataclasses.replace(d, light_gradient=1.2), {}),
        ("4 glare gaps of 4 px", dataclasses.replace(d, glints=4), {}),
        ("distractor", dataclasses.replace(d, distractor=True), {}),
        ("pointing left", d, dict(base=(1800.0, 540.3), deg=180.0)),
        ("pointing up (150 mm)", d, dict(loads=LOADS_150, length=150.0, base=(960.3, 1050.0), deg=90.0)),
        ("pointing down (150 mm)", d, dict(loads=LOADS_150, length=150.0, base=(960.3, 30.0), deg=270.0)),
    ]
    print("| condition | cases | mean dist [mm] (worst case) | max dist [mm] | length err [%] (worst) | tip err [mm] (worst) | base err [mm] (worst) |")
    print("|---|---|---|---|---|---|---|")
    for name, opts, kw in conds:
        ds = root / ("acc-" + "".join(ch if ch.isalnum() else "_" for ch in name)) / "ds"
        if not (ds / "images").is_dir():
            ds = make_dataset(ds.parent, opts, **kw)
        cfg = load_config(ds / "crest.toml")
        ms = []
        for p in sorted((ds / "images").iterdir()):
            shape = segment_case(cv2.imread(str(p)), cfg)
            xz = (base_from_pixel(cfg.camera, shape.points) * 1e3)[:, [0, 2]]
            ms.append(accuracy(xz, shape.length * cfg.camera.mm_per_px, true_centreline(ds, p.stem), cfg.rod.length * 1e3))
        mean = np.mean([m["mean"] for m in ms])
        print(
            f"| {name} | {len(ms)} | {mean:.4f} ({max(m['mean'] for m in ms):.4f}) | {max(m['max'] for m in ms):.3f} | "
            f"{100 * np.mean([m['length_rel'] for m in ms]):.3f} ({100 * max(m['length_rel'] for m in ms):.3f}) | "
            f"{np.mean([m['tip'] for m in ms]):.3f} ({max(m['tip'] for m in ms):.3f}) | "
            f"{np.mean([m['base'] for m in ms]):.3f} ({max(m['base'] for m in ms):.3f}) |"
        )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--keep", type=Path, default=None, help="reuse/keep the rendered datasets here")
    ap.add_argument("--accuracy", action="store_true", help="print the accuracy table instead of timings")
    args = ap.parse_args()
    if args.accuracy:
        accuracy_table(args.keep or Path(tempfile.mkdtemp(prefix="bench_segment.")))
        return

    import cv2

    from crest.engine import QUIET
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
        t_dec, t_seg, t_both, cpu = [], [], [], []
        for _ in range(args.repeat):
            for p in paths:
                c0 = time.process_time()
                t0 = time.perf_counter()
                img = read_image(p)
                t1 = time.perf_counter()
                segment_case(img, cfg)
                t2 = time.perf_counter()
                cpu.append(time.process_time() - c0)
                t_dec.append(t1 - t0)
                t_seg.append(t2 - t1)
                t_both.append(t2 - t0)
        stage = {}
        for jobs in (1, 2):
            stage[jobs] = []
            for _ in range(args.repeat):
                with tempfile.TemporaryDirectory() as out:
                    t0 = time.perf_counter()
                    segment(ds, out, jobs=jobs, verbosity=QUIET)
                    stage[jobs].append((time.perf_counter() - t0) / len(paths))
        ms = lambda v: f"{1e3 * float(np.median(v)):.1f}"  # noqa: E731
        rows.append((name, len(paths), ms(t_dec), ms(t_seg), ms(t_both), ms(cpu), ms(stage[1]), ms(stage[2])))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"cv2 {cv2.__version__}, {cv2.getNumThreads()} OpenCV threads, {os.cpu_count()} CPUs, load average {load:.1f}; median per image, ms\n")
    print("| images | n | decode | segment core | decode + segment | (its CPU time) | whole stage, serial | whole stage, --jobs 2 |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(map(str, r)) + " |")


if __name__ == "__main__":
    main()
