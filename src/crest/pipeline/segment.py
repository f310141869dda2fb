"""``crest segment``: camera images of a painted rod -> ``shapes.parquet`` (kind ``rod-image``).

Reads ``DATASET/crest.toml`` and every image in ``DATASET/images/`` (the case
id is the file stem), runs :func:`crest.vision.segment_rod` on each, converts
the points to millimetres in the base frame and writes, atomically,
``DIR/shapes.parquet`` (contract columns) and one QA overlay per case,
``DIR/segment/<case>.png``.  A case that fails is recorded in
``DIR/failures.parquet`` and does not stop the others.
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from ..schemas import SHAPES_COLUMNS, CrestInputError, base_from_pixel, load_config
from ..vision import DEFAULT_STEP_PX, RodShape, SegmentError, segment_rod
from ._images import IMAGE_EXTENSIONS, find_images, read_image  # noqa: F401  (re-exported)
from ..engine import output_dir
from ..engine import NORMAL, Case, CaseFailed, CaseOutput, digest_file, run_stage

STAGE = "segment"
#: recovered length differing from ``[rod] length_mm`` by more than this is reported (a warning;
#: a failure above ``[segment] max_length_error_pct``)
LENGTH_WARN = 0.005
#: apparent width differing from ``[rod] diameter_mm`` by more than this is reported
WIDTH_WARN = 0.10
#: contract-1 camera: the apparent width changing by more than this from base to tip is reported
#: (perspective: the camera is not square to the rod's plane).  A frontal camera gives |0.1-0.45| %
#: on the sample and bench renders, 3 deg of tilt about the screen's vertical axis ~3 %
WIDTH_TREND_WARN = 0.015
#: [px] rod-coloured track behind ``base_px`` (away from the rod) beyond which the base pixel is
#: reported as not at the rod's end
BEHIND_WARN_PX = 4.0


@dataclass
class CaseSummary:
    case: str
    n_points: int
    length_mm: float
    length_error: float  # relative to [rod] length_mm
    width_px: float
    width_mm: float
    warnings: list = dataclasses.field(default_factory=list)

    def line(self, rod_length_mm: float) -> str:
        pct = f"{100 * self.length_error:+.2f}".replace("-0.00", "+0.00")
        msg = (
            f"{self.case}: {self.n_points} points, length {self.length_mm:.2f} mm "
            f"({pct} % of {rod_length_mm:g} mm), width {self.width_px:.2f} px ({self.width_mm:.3f} mm)"
        )
        for w in self.warnings:
            msg += f"; warning: {w}"
        return msg


def width_trend(shape: RodShape) -> float:
    """Relative change of the rod's apparent width from base to tip (a straight-line fit over the sections)."""
    from ..vision import chord_length

    if shape.widths is None or len(shape.widths) < 8:
        return 0.0
    lam = chord_length(shape.centres)
    A = np.stack([np.ones_like(lam), lam / max(lam[-1], 1e-9)], axis=1)
    (c0, c1), *_ = np.linalg.lstsq(A, shape.widths, rcond=None)
    return float(c1 / c0) if c0 > 0 else 0.0


def behind_base(img: np.ndarray, cfg, shape: RodShape) -> float:
    """[px] how far the rod's colour continues from ``base_px`` away from the rod (0: the base is at its end)."""
    from ..vision import LazyMask
    from ..vision._profile import sample

    bx, by = cfg.camera.base_px
    th = np.deg2rad(cfg.camera.base_direction_deg)
    tau = np.array([np.cos(th), -np.sin(th)])
    nu = np.array([-tau[1], tau[0]])
    half = 0.5 * shape.expected_width
    reach = 60.0 + 2 * shape.expected_width
    u = np.arange(1.0, reach, 1.0)
    t = np.linspace(-0.6 * half, 0.6 * half, 7)
    base = np.asarray(shape.points[0], float)
    px = base[0] - u[:, None] * tau[0] + t[None, :] * nu[0]
    py = base[1] - u[:, None] * tau[1] + t[None, :] * nu[1]
    m, (ox, oy) = LazyMask(img, cfg.segment.hsv_low, cfg.segment.hsv_high, shape.threshold).crop(int(px.min()) - 2, int(py.min()) - 2, int(px.max()) + 3, int(py.max()) + 3)
    if m.size == 0:
        return 0.0
    frac = sample(m, px - ox, py - oy)[..., 0].mean(axis=1) / 255.0
    off = np.nonzero(frac < 0.5)[0]
    return float(u[off[0]] - 1.0) if off.size else float(reach)


def sanity(img: np.ndarray, shape: RodShape, cfg, length_mm: float, width_mm: float, model=None) -> list:
    """The warnings of one segmented image (docs/segment.md, "Warnings"): length, width, perspective, base pixel."""
    out = []
    L_mm, d_mm = cfg.rod.length * 1e3, cfg.rod.diameter * 1e3
    rl, rw = length_mm / L_mm - 1.0, width_mm / d_mm - 1.0
    trend = width_trend(shape) if model is None else 0.0
    behind = behind_base(img, cfg, shape)
    if abs(rl) > LENGTH_WARN:
        why = "the rod partly hidden, or the wrong [rod] length_mm"
        if behind > BEHIND_WARN_PX:
            why = "the base pixel is not at the rod's end (see the base warning)"
        elif model is None and abs(trend) > WIDTH_TREND_WARN:
            why = "the camera is probably not square to the rod's plane, or its lens distorts (see the width warning); calibrate it with [camera.plane] (docs/own-data.md)"
        elif model is None and abs(rw - rl) < 0.02:
            why = f"the width is off by as much ({100 * rw:+.1f} %): [camera] mm_per_px is probably off by {100 * rl:+.1f} %"
        elif model is None:
            why = "the camera tilted or the lens distorting (calibrate it: [camera.plane], docs/own-data.md), " + why
        elif cfg.camera.plane is None:
            why = "without [camera.plane] a tilt of the camera is not measured, and mm_per_px must be the scale at the base; " + why
        out.append(f"length differs from [rod] length_mm by more than {100 * LENGTH_WARN:g} % ({100 * rl:+.2f} %): {why}")
    if abs(rw) > WIDTH_WARN:
        scale = "[camera] mm_per_px off, " if model is None else ""
        out.append(f"apparent width {width_mm:.3f} mm differs from [rod] diameter_mm {d_mm:g} by {100 * rw:+.0f} %: {scale}a blurred outline, or the wrong diameter")
    if abs(trend) > WIDTH_TREND_WARN:
        out.append(
            f"the rod's apparent width changes by {100 * trend:+.1f} % from base to tip: the image scale is not uniform, "
            "the camera is probably tilted relative to the rod's plane (perspective) or its lens distorts; a single mm_per_px cannot describe it: "
            "calibrate the camera with [camera.plane] (docs/own-data.md)"
        )
    if behind > BEHIND_WARN_PX:
        out.append(
            f"the rod continues {behind:.0f} px behind [camera] base_px (away from the tip): the base pixel is not at the rod's end "
            "(the clamp exit), so arc lengths and load locations are offset by about that much"
        )
    side = float(np.linalg.norm(np.asarray(shape.points[0]) - np.asarray(cfg.camera.base_px)))
    if side > 0.5 * shape.expected_width:
        out.append(f"[camera] base_px is {side:.1f} px beside the rod's centreline")
    return out


#: bump when the extracted points change, so cached results are recomputed
#: (2: rod ends over dark holes, outlying-width sections dropped)
SEGMENTER_VERSION = 2


def overlay(img: np.ndarray, shape: RodShape, margin: int = 40) -> np.ndarray:
    """QA picture: the image around the rod with the mask outline (yellow), the window path
    (cyan rectangles), the refined centreline (blue) and the output points (red, tip and base white)."""
    pts = np.vstack([shape.points, shape.track.windows])
    h, w = img.shape[:2]
    x0, y0 = (np.floor(pts.min(axis=0)) - margin).astype(int).clip(0)
    x1, y1 = (np.ceil(pts.max(axis=0)) + margin).astype(int)
    x1, y1 = min(x1, w), min(y1, h)
    out = img[y0:y1, x0:x1].copy()
    S = 4  # cv2 sub-pixel bits
    off = np.array([x0, y0], float)

    def fp(p):
        return np.round((np.asarray(p) - off) * (1 << S)).astype(np.int32)

    contours, _ = cv2.findContours(np.ascontiguousarray(shape.mask[y0:y1, x0:x1]), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, (0, 230, 255), 1)
    half_len, half_wid = 0.5 * shape.step, max(shape.expected_width, 3.0)
    # each window: centred at q, aligned with the direction from the previous shape point
    q = shape.track.windows
    prev = np.vstack([2 * shape.track.points[0] - q[0], shape.track.points[:-1]])
    tau = q - prev
    tau /= np.maximum(np.linalg.norm(tau, axis=1, keepdims=True), 1e-9)
    nu = np.stack([-tau[:, 1], tau[:, 0]], axis=1)
    corners = [q + a * half_len * tau + b * half_wid * nu for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    quads = fp(np.stack(corners, axis=1))  # (M, 4, 2)
    cv2.polylines(out, list(quads), True, (255, 255, 0), 1, cv2.LINE_AA, S)
    cv2.polylines(out, [fp(shape.centres)], False, (255, 80, 0), 1, cv2.LINE_AA, S)
    pts = fp(shape.points)
    for p in pts[1:-1]:
        cv2.circle(out, (int(p[0]), int(p[1])), 2 << S, (0, 0, 255), -1, cv2.LINE_AA, S)
    for p in (pts[0], pts[-1]):
        cv2.circle(out, (int(p[0]), int(p[1])), 3 << S, (255, 255, 255), 1, cv2.LINE_AA, S)
    return out


#: [px] spacing of the centreline handed from the image to the camera model (resampled in mm after)
CAMERA_DENSE_PX = 1.0


def segment_case(img: np.ndarray, cfg, spacing_mm: float | None = None, hsv_low=None, hsv_high=None, model=None) -> RodShape:
    """:func:`crest.vision.segment_rod` with the dataset's camera, rod and [segment] settings.

    ``model``: a contract-2 camera (:class:`crest.vision._camera.PlaneCamera`); the rod is then
    followed in the image as taken with the local scale at the base, and its centreline returned
    every ``CAMERA_DENSE_PX`` px, to be mapped to millimetres by :func:`shape_frame`.
    """
    cam = cfg.camera
    h, w = img.shape[:2]
    bx, by = cam.base_px
    if not (0 <= bx <= w - 1 and 0 <= by <= h - 1):
        raise SegmentError(f"{cfg.path.as_posix()}: field '[camera] base_px': ({bx:g}, {by:g}) is outside the {w}x{h} image")
    scale = cam.mm_per_px if model is None else model.mm_per_px_at(cam.base_px)
    k = 1e3 / scale  # px per metre
    spacing_px = DEFAULT_STEP_PX if spacing_mm is None else spacing_mm / scale
    if model is not None:
        spacing_px = CAMERA_DENSE_PX
    return segment_rod(
        img,
        cam.base_px,
        cam.base_direction_deg,
        cfg.rod.diameter * k,
        cfg.rod.length * k,
        hsv_low=cfg.segment.hsv_low if hsv_low is None else hsv_low,
        hsv_high=cfg.segment.hsv_high if hsv_high is None else hsv_high,
        spacing_px=spacing_px,
        mode=cfg.segment.mode,
        polarity=cfg.segment.polarity,
    )


def _through_camera(shape: RodShape, model, spacing_mm: float):
    """``(s_mm, points_mm (N, 3))``: the dense pixel centreline mapped to the rod's plane by the
    lens and the homography, resampled there at even arc-length spacing (both ends kept)."""
    from scipy.interpolate import CubicSpline

    from ..vision import chord_length, resample_even

    p = model.base_from_pixel(shape.points) * 1e3
    xz = p[:, [0, 2]]
    lam = chord_length(xz)
    s, q = resample_even(CubicSpline(lam, xz), 0.0, float(lam[-1]), spacing_mm)
    return s, np.stack([q[:, 0], np.zeros(len(q)), q[:, 1]], axis=1)


def shape_frame(case: str, shape: RodShape, cam, model=None, spacing_mm: float | None = None) -> pd.DataFrame:
    """Contract rows of one case: millimetres in the base frame (image x-z plane, y = 0).

    With a camera ``model`` the points are mapped through it and resampled at ``spacing_mm``
    (default: ``DEFAULT_STEP_PX`` at the local scale of the base).
    """
    if model is None:
        p = base_from_pixel(cam, shape.points) * 1e3
        s = shape.s * cam.mm_per_px
    else:
        if spacing_mm is None:
            spacing_mm = DEFAULT_STEP_PX * model.mm_per_px_at(cam.base_px)
        s, p = _through_camera(shape, model, spacing_mm)
    return pd.DataFrame({"case": case, "point": np.arange(len(p)), "s_mm": s, "x_mm": p[:, 0], "y_mm": p[:, 1], "z_mm": p[:, 2]})


#: fast lossless PNG for the overlays (noisy photos: SUB filter + Huffman only is 3x faster than level 1)
_PNG_FAST = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]


def segment_image(payload) -> CaseOutput:
    """Engine worker (top level, picklable payload ``(case, path, cfg, spacing_mm, overlays)``).

    Decodes and segments one image; returns its ``shapes`` rows, its QA overlay and the
    report line.  Bad input raises :class:`CaseFailed` with a one-line reason naming the file.
    """
    case, path, cfg, spacing_mm, overlays, *rest = payload
    model = rest[0] if rest else None
    try:
        img = read_image(path)
        shape = segment_case(img, cfg, spacing_mm, model=model)
    except (ValueError, np.linalg.LinAlgError) as e:  # SegmentError, or a numerical dead end on a strange image
        msg = str(e) if isinstance(e, SegmentError) else f"cannot follow the rod: {e}"
        raise CaseFailed(msg if msg.startswith(cfg.path.as_posix()) else f"{Path(path).as_posix()}: {msg}") from None
    rows = shape_frame(case, shape, cfg.camera, model, spacing_mm)
    L_mm = cfg.rod.length * 1e3
    length = float(rows["s_mm"].iloc[-1])
    if model is None:
        width_mm = shape.width * cfg.camera.mm_per_px
    else:  # each section at its own local scale
        idx = np.linspace(0, len(shape.centres) - 1, min(24, len(shape.centres))).astype(int)
        width_mm = float(np.mean([shape.widths[i] * model.mm_per_px_at(shape.centres[i]) for i in idx]))
    warnings = sanity(img, shape, cfg, length, width_mm, model)
    err = length / L_mm - 1.0
    if abs(err) > cfg.segment.max_length_error_pct / 100:
        raise CaseFailed(
            f"{Path(path).as_posix()}: the segmented length {length:.2f} mm differs from [rod] length_mm {L_mm:g} by {100 * err:+.2f} % "
            f"(more than [segment] max_length_error_pct = {cfg.segment.max_length_error_pct:g}): " + "; ".join(warnings)
        )
    note = CaseSummary(case, len(rows), length, err, shape.width, width_mm, warnings).line(L_mm)
    files = {}
    if overlays:
        if model is not None:  # the output points, drawn where they are in the image
            p = rows[["x_mm", "y_mm", "z_mm"]].to_numpy() * 1e-3
            shape = dataclasses.replace(shape, points=model.pixel_from_base(p))
        ok, buf = cv2.imencode(".png", overlay(img, shape), _PNG_FAST)
        if ok:
            files["overlay"] = buf.tobytes()
    return CaseOutput(tables={"shapes": rows}, files=files, note=note.split(": ", 1)[1])


def segment(dataset, out=None, *, spacing_mm: float | None = None, overlays: bool = True, force: bool = False, jobs: int = 1, scheduler=None, verbosity: int = NORMAL, log=None):
    """Segment every image of ``dataset`` on the batch engine; returns its :class:`StageResult`.

    Cached per image (content hash) and per setting (camera, rod, ``[segment]``,
    ``spacing_mm``, ``overlays``): a rerun recomputes only what changed.  ``jobs``
    worker processes or a dask ``scheduler`` give identical results.
    """
    dataset = Path(dataset)
    cfg = load_config(dataset / "crest.toml")
    if cfg.kind != "rod-image":
        raise CrestInputError(cfg.path, f"crest segment needs kind rod-image, got {cfg.kind!r}", field="[dataset] kind")
    if spacing_mm is not None and not (np.isfinite(spacing_mm) and spacing_mm > 0):
        raise CrestInputError(None, f"--spacing-mm must be a positive number, got {spacing_mm!r}")
    found, bad = find_images(dataset / "images")
    model = None
    if cfg.camera.real:  # contract 2: the camera from DIR/camera.yml, calibrated first when missing or stale
        from .calibrate_camera import camera_model

        say = log if log is not None else (lambda m: print(m, file=sys.stderr) if verbosity >= NORMAL else None)
        model, camera_digest = camera_model(dataset, cfg, output_dir(dataset, out), log=say)
    extra = (model,) if model is not None else ()
    cases = {case: Case(digest_file(path), (case, path, cfg, spacing_mm, overlays, *extra)) for case, path in found}
    settings = {
        "segmenter": SEGMENTER_VERSION,
        "spacing_mm": spacing_mm,
        "overlays": overlays,
        "segment": dataclasses.asdict(cfg.segment),
        "camera": dataclasses.asdict(cfg.camera),
        "rod": dataclasses.asdict(cfg.rod),
        "config_file": cfg.path.relative_to(dataset).as_posix(),  # relative: a moved dataset keeps its cache
    }
    if model is not None:
        settings["camera_model"] = camera_digest
    return run_stage(
        STAGE,
        output_dir(dataset, out),
        cases,
        segment_image,
        tables={"shapes": SHAPES_COLUMNS},
        settings=settings,
        files={"overlay": STAGE + "/{case}.png"},
        failures=bad,
        force=force,
        jobs=jobs,
        scheduler=scheduler,
        verbosity=verbosity,
    )
