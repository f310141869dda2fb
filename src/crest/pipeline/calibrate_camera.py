"""``crest calibrate`` for kind ``rod-image`` with a real camera (contract 2, ``[camera]``).

Reads the lens from ``[camera] intrinsics`` (an OpenCV FileStorage YAML with
``camera_matrix`` and ``distortion_coefficients``; ROS ``camera_calibration``
files, whose matrices are ``{rows, cols, data}`` maps, are read too) or
calibrates it from the chessboard views of ``[camera] calibration_images``
(``cv2.findChessboardCorners`` + ``cv2.cornerSubPix`` -> ``cv2.calibrateCamera``);
without either the lens is distortion-free.  The chessboard of ``[camera.plane]``
gives the homography from undistorted pixels to millimetres in the rod's plane.

Writes ``DIR/calibration.parquet`` (``parameter, value, std, unit``), ``DIR/camera.yml``
(OpenCV format: reusable as ``intrinsics``; it also holds ``plane_homography``)
and the QA overlay ``DIR/calibrate/camera.png``.  :func:`camera_model` gives the
segmenter the camera, calibrating first when the results are missing or stale.
"""

from __future__ import annotations

import glob as _glob
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from ..schemas import CrestInputError, load_config, typed_frame
from ..vision._camera import DIST_LENGTHS, Lens, PlaneCamera, calibrate_lens, find_chessboard, frontal_homography, plane_homography, plane_tilt_deg
from .._files import atomic_write_bytes, atomic_write_parquet, atomic_write_text
from ..engine import output_dir, record_failures

#: bump when the camera written for the same inputs changes
CALIBRATOR_VERSION = 2
#: fewest chessboard views with a found board the lens is calibrated from.  Each view's homography
#: gives two equations on the camera matrix (Zhang 2000), so three views are the bare minimum for
#: ``fx fy cx cy``; the distortion (``k1 k2 p1 p2``) needs views that put corners across the field,
#: and below five the fit's parameters trade off (OpenCV's docs suggest 10 or more)
MIN_VIEWS = 5
#: why MIN_VIEWS, in the messages
_WHY_VIEWS = (
    f"at least {MIN_VIEWS} are needed: each view gives only two equations on the focal lengths and the principal point, "
    "and the lens distortion needs corners across the field (about 10 in varied poses is good)"
)
#: a reprojection RMS above this [px] is reported as a warning
REPROJECTION_WARN_PX = 0.5
#: [px] a base pixel farther than this from the rod's end at the clamp (as found in the first
#: image, to ~1.5 px on simulated images) is reported with the proposed pixel
BASE_WARN_PX = 5.0
#: a view whose reprojection RMS is above this many times the views' median (and above
#: REPROJECTION_WARN_PX) is left out of the lens fit
OUTLIER_VIEW = 3.0
CAMERA_YML = "camera.yml"
OVERLAY = "calibrate/camera.png"
CALIBRATION_COLUMNS = {"parameter": "string", "value": "float64", "std": "float64", "unit": "string"}


def needs_calibrating(dataset, cfg) -> bool:
    """True when the dataset's ``[camera]`` uses a contract-2 key (a lens or a plane to measure)."""
    cam = getattr(cfg, "camera", None)
    return cam is not None and cam.real


def _rel(cfg, field: str, value: str) -> str:
    if Path(value).is_absolute():
        raise CrestInputError(cfg.path, f"must be relative to the dataset folder, got {value!r}", field=field)
    return value


def _inputs(cfg) -> list:
    cam = cfg.camera
    pats = []
    if cam.intrinsics:
        pats.append(_rel(cfg, "[camera] intrinsics", cam.intrinsics))
    elif cam.calibration_images:
        pats.append(_rel(cfg, "[camera] calibration_images", cam.calibration_images))
    if cam.plane:
        pats.append(_rel(cfg, "[camera.plane] image", cam.plane.image))
    return pats


def _settings(cfg) -> dict:
    import dataclasses

    return {"calibrator": CALIBRATOR_VERSION, "camera": dataclasses.asdict(cfg.camera)}


def _digest(dataset, cfg) -> str:
    from ..engine import digest_inputs

    return digest_inputs(dataset, _inputs(cfg), _settings(cfg))


def _read_grey(path: Path, cfg, field: str) -> np.ndarray:
    from ._images import read_image
    from ..vision import SegmentError

    try:
        img = read_image(path)
    except SegmentError as e:
        raise CrestInputError(path, str(e), field=field) from None
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def _matrix(fs, node_name: str, path, shape=None):
    node = fs.getNode(node_name)
    if node.empty():
        return None
    m = node.mat()
    if m is None and node.isMap() and not node.getNode("data").empty():  # ROS camera_calibration layout
        data = node.getNode("data")
        m = np.array([data.at(i).real() for i in range(data.size())], float)
        rows, cols = int(node.getNode("rows").real() or 1), int(node.getNode("cols").real() or m.size)
        if rows * cols == m.size:
            m = m.reshape(rows, cols)
    if m is None:
        raise CrestInputError(path, "is not a matrix (an !!opencv-matrix, or a map with rows, cols, data)", field=node_name)
    m = np.asarray(m, float)
    if shape is not None and m.shape != shape:
        raise CrestInputError(path, f"must be {shape[0]}x{shape[1]}, got {'x'.join(map(str, m.shape))}", field=node_name)
    if not np.all(np.isfinite(m)):
        raise CrestInputError(path, "has a non-finite value", field=node_name)
    return m


def read_intrinsics(path) -> tuple[Lens, tuple | None]:
    """``(lens, (width, height) or None)`` from an OpenCV FileStorage YAML (or ROS's layout)."""
    path = Path(path)
    if not path.is_file():
        raise CrestInputError(path, "file not found ([camera] intrinsics)")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_FORMAT_YAML)
        ok = fs.isOpened()
    except cv2.error as e:
        raise CrestInputError(path, f"not an OpenCV FileStorage YAML: {' '.join(str(e).split())[:200]}") from None
    if not ok:
        raise CrestInputError(path, "cannot be opened as an OpenCV FileStorage YAML")
    try:
        K = _matrix(fs, "camera_matrix", path, (3, 3))
        if K is None:
            raise CrestInputError(path, "node missing (an OpenCV camera YAML has camera_matrix and distortion_coefficients)", field="camera_matrix")
        d = _matrix(fs, "distortion_coefficients", path)
        if d is None:
            raise CrestInputError(path, "node missing (an OpenCV camera YAML has camera_matrix and distortion_coefficients)", field="distortion_coefficients")
        d = d.ravel()
        if d.size not in DIST_LENGTHS:
            raise CrestInputError(path, f"must have 4, 5, 8 or 12 coefficients (OpenCV's order k1 k2 p1 p2 k3 ...), got {d.size}", field="distortion_coefficients")
        if not (K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] == 1 and K[1, 0] == 0 and K[2, 0] == 0 and K[2, 1] == 0):
            raise CrestInputError(path, "is not a camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0", field="camera_matrix")
        w, h = fs.getNode("image_width"), fs.getNode("image_height")
        size = (int(w.real()), int(h.real())) if not w.empty() and not h.empty() else None
    finally:
        fs.release()
    return Lens(K, d), size


def _count_hint(grey, inner) -> str:
    """``"; a board with AxB inner corners is there: ..."`` when a board with a nearby corner count is found, else ``""``."""
    cols, rows = inner
    for alt in dict.fromkeys([(rows, cols), (cols - 1, rows), (cols, rows - 1), (cols + 1, rows), (cols, rows + 1)]):
        if min(alt) >= 2 and alt != tuple(inner) and find_chessboard(grey, alt) is not None:
            return f"; a board with {alt[0]}x{alt[1]} inner corners is there: the corner count does not match [camera.plane] inner_corners"
    return ""


def _board(grey, cfg, path: Path, field: str, inner) -> np.ndarray:
    c = find_chessboard(grey, inner)
    if c is not None:
        return c
    hint = _count_hint(grey, inner)
    cols, rows = inner
    raise CrestInputError(
        path,
        f"no chessboard with {cols}x{rows} inner corners found (inner corners per row and per column: squares minus one; "
        f"the whole board visible, sharp, evenly lit){hint}",
        field=field,
    )


def _check_size(path, size, expected, field):
    if expected is not None and tuple(size) != tuple(expected):
        raise CrestInputError(path, f"is {size[0]}x{size[1]} px, the other camera images are {expected[0]}x{expected[1]} px (the same fixed camera?)", field=field)


def _lens(dataset: Path, cfg, size, log):
    """``(lens, fit or None, source)``."""
    cam = cfg.camera
    inner = cam.plane.inner_corners if cam.plane else None
    if cam.intrinsics:
        lens, ysize = read_intrinsics(dataset / cam.intrinsics)
        if ysize is not None and size is not None:
            _check_size(dataset / cam.intrinsics, ysize, size, "image_width")
        return lens, None, "intrinsics"
    if cam.calibration_images:
        if inner is None:
            raise CrestInputError(cfg.path, "needs [camera.plane] (its inner_corners are the views' board)", field="[camera] calibration_images")
        field = "[camera] calibration_images"
        paths = sorted(Path(p) for p in _glob.glob(str(dataset / cam.calibration_images)) if Path(p).is_file())
        if len(paths) < MIN_VIEWS:
            raise CrestInputError(cfg.path, f"{len(paths)} chessboard view(s) match {cam.calibration_images!r}; {_WHY_VIEWS}", field=field)
        corners, skipped, first_bad = [], [], None
        for p in paths:
            g = _read_grey(p, cfg, field)
            _check_size(p, (g.shape[1], g.shape[0]), size, field)
            size = size or (g.shape[1], g.shape[0])
            c = find_chessboard(g, inner)
            if c is None:  # a blurred or cut-off view: the others calibrate the lens
                skipped.append(p.relative_to(dataset).as_posix())
                first_bad = first_bad if skipped[1:] else g
            else:
                corners.append(c)
        if len(corners) < MIN_VIEWS:
            names = ", ".join(skipped)
            hint = _count_hint(first_bad, inner) if not corners else ""  # no board anywhere: perhaps the count is wrong
            raise CrestInputError(
                cfg.path,
                f"only {len(corners)} of {len(paths)} chessboard views have a board with {inner[0]}x{inner[1]} inner corners "
                f"(not found in {names}); {_WHY_VIEWS}{hint}",
                field=field,
            )
        used = [p.relative_to(dataset).as_posix() for p in paths]
        used = [u for u in used if u not in skipped]
        fit = calibrate_lens(corners, inner, size)
        outliers = []
        # a blurred view whose board is still found has corners off by pixels: it is the worst view
        # by far (its own RMS > OUTLIER_VIEW x the median, and above REPROJECTION_WARN_PX); left out
        # one at a time, the lens refitted without it, while MIN_VIEWS remain
        while len(corners) > MIN_VIEWS:
            k = int(np.argmax(fit.view_rms_px))
            worst, med = float(fit.view_rms_px[k]), float(np.median(fit.view_rms_px))
            if worst <= max(OUTLIER_VIEW * med, REPROJECTION_WARN_PX):
                break
            outliers.append((used.pop(k), worst, med))
            corners.pop(k)
            fit = calibrate_lens(corners, inner, size)
        n = len(corners)
        for name in skipped:
            log(
                f"calibrate: warning: {name}: no chessboard with {inner[0]}x{inner[1]} inner corners found "
                f"(blurred, cut off by the frame, or unevenly lit): view skipped, {n} of {len(paths)} views used"
            )
        for name, worst, med in outliers:
            log(
                f"calibrate: warning: {name}: its corners are {worst:.2f} px RMS off the lens fit, the other views' median {med:.3f} px "
                f"(blurred or moved): view left out, {n} of {len(paths)} views used"
            )
        fit.n_skipped = len(skipped) + len(outliers)
        log(
            f"calibrate: lens from {fit.n_views} views ({fit.n_corners} corners)"
            + (f", {fit.n_skipped} of {len(paths)} left out" if fit.n_skipped else "")
            + f": reprojection RMS {fit.rms_px:.3f} px"
        )
        return fit.lens, fit, "views"
    return Lens.ideal(), None, "none"


def calibrate_camera(dataset, out=None, *, log=print, force: bool = False):
    """Calibrate the dataset's camera; writes calibration.parquet, camera.yml and the overlay.

    Returns ``(table, failures)`` (failures: ``[]``; bad input raises :class:`CrestInputError`
    before anything is written).  Up to date (same inputs and settings): nothing is recomputed.
    """
    dataset = Path(dataset)
    cfg = load_config(dataset / "crest.toml")
    out_dir = output_dir(dataset, out)
    digest = _digest(dataset, cfg)
    table_path = out_dir / "calibration.parquet"
    if not force and _current(out_dir, digest):
        log("calibrate: camera up to date")
        lens, H = read_camera_yaml(out_dir / CAMERA_YML)
        check_base_pixel(dataset, cfg, PlaneCamera(lens, H, cfg.camera.base_px, cfg.camera.base_direction_deg), log)
        return pd.read_parquet(table_path), []
    cam = cfg.camera
    plane_img = None
    size = None
    if cam.plane:
        ppath = dataset / cam.plane.image
        if not ppath.is_file():
            raise CrestInputError(cfg.path, f"{ppath.as_posix()}: file not found", field="[camera.plane] image")
        plane_img = _read_grey(ppath, cfg, "[camera.plane] image")
        size = (plane_img.shape[1], plane_img.shape[0])
        _check_base(cfg, size)
    lens, fit, source = _lens(dataset, cfg, size, log)
    rows = []

    def row(p, v, u, s=float("nan")):
        rows.append((p, float(v), float(s), u))

    if cam.plane:
        corners = _board(plane_img, cfg, dataset / cam.plane.image, "[camera.plane] image", cam.plane.inner_corners)
        pf = plane_homography(lens, corners, cam.plane.inner_corners, cam.plane.square_mm)
        H = pf.H
    else:
        corners, pf = None, None
        # a lens and a frontal scale: mm_per_px is the image's local scale at the base (a ruler
        # there), about the undistorted pixels
        b, e = np.asarray(cam.base_px, float), 0.5
        q = lens.ideal_from_pixel(b[None, :] + np.array([[e, 0.0], [-e, 0.0], [0.0, e], [0.0, -e]]))
        m = np.sqrt(abs(np.linalg.det(np.stack([(q[0] - q[1]) / (2 * e), (q[2] - q[3]) / (2 * e)], axis=1))))
        H = frontal_homography(cam.mm_per_px / m)
    if size is not None:
        _check_base(cfg, size)
    model = PlaneCamera(lens, H, cam.base_px, cam.base_direction_deg)
    K, d = lens.K, lens.dist
    if source != "none":
        std = getattr(fit, "std", None)
        for i, (p, v) in enumerate((("fx", K[0, 0]), ("fy", K[1, 1]), ("cx", K[0, 2]), ("cy", K[1, 2]))):
            row(p, v, "px", std[i] if std is not None else float("nan"))
        for i, name in enumerate(("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4")[: d.size]):
            row(name, d[i], "", std[4 + i] if std is not None and 4 + i < len(std) else float("nan"))
    if fit is not None:
        row("reprojection_rms_px", fit.rms_px, "px")
        row("views", fit.n_views, "count")
        row("view_corners", fit.n_corners, "count")
        row("views_skipped", fit.n_skipped, "count")
    if pf is not None:
        row("plane_reprojection_rms_px", pf.rms_px, "px")
        row("plane_rms_mm", pf.rms_mm, "mm")
        row("plane_corners", pf.n_corners, "count")
    row("mm_per_px_at_base", model.mm_per_px_at(cam.base_px), "mm/px")
    row("anisotropy_at_base", model.anisotropy_at(cam.base_px), "")
    tilt = float("nan")
    if pf is not None:
        tilt = plane_tilt_deg(H, lens.K if source != "none" else None, size)
        row("plane_tilt_deg", tilt, "deg")
    warnings = []
    for name, v in ((r[0], r[1]) for r in rows):
        if name in ("reprojection_rms_px", "plane_reprojection_rms_px") and v > REPROJECTION_WARN_PX:
            warnings.append(
                f"calibrate: warning: {name} {v:.2f} px is above {REPROJECTION_WARN_PX} px: a blurred or moved view, a board that is not flat, "
                "or the wrong inner_corners; remove the worst views or retake them (docs/own-data.md)"
            )
    table = typed_frame(pd.DataFrame(rows, columns=list(CALIBRATION_COLUMNS)), CALIBRATION_COLUMNS)
    yml = camera_yaml(lens, H, size)
    overlay = None
    if plane_img is not None:
        ok, buf = cv2.imencode(".png", camera_overlay(plane_img, model, corners, cam.plane), [cv2.IMWRITE_PNG_COMPRESSION, 1])
        overlay = buf.tobytes() if ok else None
    atomic_write_text(out_dir / CAMERA_YML, yml)
    if overlay is not None:
        atomic_write_bytes(out_dir / OVERLAY, overlay)
    atomic_write_parquet(table, table_path, inputs_digest=digest)
    record_failures(out_dir, "calibrate", [], inputs_digest=digest)
    for wline in warnings:
        log(wline)
    check_base_pixel(dataset, cfg, model, log)
    log(
        f"calibrate: camera ({source} lens{', plane board' if pf is not None else ''}): "
        + (f"plane RMS {pf.rms_px:.3f} px ({pf.rms_mm:.4f} mm), " if pf is not None else "")
        + f"{model.mm_per_px_at(cam.base_px):.5f} mm/px at the base"
        + (f", the plane tilted {tilt:.2f} deg from the image plane" if pf is not None else " (no [camera.plane]: a tilt is not measured)")
    )
    return table, []


def check_base_pixel(dataset: Path, cfg, model: PlaneCamera, log) -> None:
    """Warn when ``[camera] base_px`` is more than ``BASE_WARN_PX`` from where the rod leaves the
    clamp in the first rod image (:func:`crest.vision._base.propose_base`), naming that pixel.

    Silent when there is no image, it cannot be read, the rod is not found near ``base_px``, or
    ``[segment] mode = "grey"`` (the proposal uses the HSV box)."""
    from ..vision import SegmentError
    from ..vision._base import propose_base
    from ._images import find_images, read_image  # not .segment: segment imports this module (tests/test_layers.py)

    if cfg.segment.mode != "hsv":
        return
    try:
        found, _ = find_images(dataset / "images")
        if not found:
            return
        _, path = found[0]
        img = read_image(path)
    except (CrestInputError, SegmentError):
        return
    cam = cfg.camera
    width = cfg.rod.diameter * 1e3 / model.mm_per_px_at(cam.base_px)
    p = propose_base(img, cam.base_px, cam.base_direction_deg, width, cfg.segment.hsv_low, cfg.segment.hsv_high)
    if p is None or p.offset_px <= BASE_WARN_PX:
        return
    where = []
    if abs(p.along_px) > 1.0:
        where.append(f"{abs(p.along_px):.0f} px " + ("before the rod's end (in the clamp)" if p.along_px > 0 else "inside the rod"))
    if abs(p.across_px) > 1.0:
        where.append(f"{abs(p.across_px):.0f} px beside its axis")
    log(
        f"calibrate: warning: in {path.relative_to(dataset).as_posix()} the rod leaves the clamp at ({p.px[0]:.1f}, {p.px[1]:.1f}) px, "
        f"{p.offset_px:.0f} px from [camera] base_px ({cam.base_px[0]:g}, {cam.base_px[1]:g}), which lies {' and '.join(where)}: "
        "arc lengths and load locations are measured from base_px; set it there if that is the clamp exit (docs/own-data.md)"
    )


def _check_base(cfg, size):
    w, h = size
    bx, by = cfg.camera.base_px
    if not (0 <= bx <= w - 1 and 0 <= by <= h - 1):
        raise CrestInputError(cfg.path, f"({bx:g}, {by:g}) is outside the {w}x{h} image", field="[camera] base_px")


def _current(out_dir: Path, digest: str) -> bool:
    import pyarrow.parquet as pq

    path = out_dir / "calibration.parquet"
    if not (path.exists() and (out_dir / CAMERA_YML).exists()):
        return False
    try:
        md = pq.read_schema(path).metadata or {}
    except OSError:
        return False
    return md.get(b"inputs_digest", b"").decode() == digest


def camera_yaml(lens: Lens, H, size) -> str:
    """OpenCV FileStorage YAML text: camera_matrix, distortion_coefficients, plane_homography [, image size]."""
    fs = cv2.FileStorage("camera.yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)
    if size is not None:
        fs.write("image_width", int(size[0]))
        fs.write("image_height", int(size[1]))
    fs.write("camera_matrix", np.asarray(lens.K, float))
    fs.write("distortion_coefficients", np.asarray(lens.dist, float).reshape(1, -1))
    fs.writeComment("plane_homography: undistorted pixels -> millimetres in the rod's plane (crest)")
    fs.write("plane_homography", np.asarray(H, float))
    return fs.releaseAndGetString()


def read_camera_yaml(path):
    """``(lens, H)`` from a ``camera.yml`` written by :func:`camera_yaml`."""
    lens, _ = read_intrinsics(path)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_FORMAT_YAML)
    try:
        H = _matrix(fs, "plane_homography", path, (3, 3))
    finally:
        fs.release()
    if H is None:
        raise CrestInputError(path, "node missing: run crest calibrate again", field="plane_homography")
    return lens, H


def camera_model(dataset, cfg, out_dir, *, log=print):
    """``(PlaneCamera, digest)`` of a contract-2 camera, calibrating first when missing or stale; None for contract 1."""
    if not needs_calibrating(dataset, cfg):
        return None
    dataset, out_dir = Path(dataset), Path(out_dir)
    digest = _digest(dataset, cfg)
    if not _current(out_dir, digest):
        calibrate_camera(dataset, out_dir, log=log)
    lens, H = read_camera_yaml(out_dir / CAMERA_YML)
    return PlaneCamera(lens, H, cfg.camera.base_px, cfg.camera.base_direction_deg), digest


def camera_overlay(grey, model: PlaneCamera, corners, plane) -> np.ndarray:
    """QA picture: detected corners (green), the board grid reprojected through the camera (red),
    the base point and the base frame's z (blue, 20 mm) and x (yellow, 10 mm) axes."""
    from ..vision._camera import board_points

    img = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    S = 4

    def fp(p):
        return np.round(np.asarray(p) * (1 << S)).astype(np.int32)

    cols, rows = plane.inner_corners
    grid = board_points(plane.inner_corners, plane.square_mm)
    for j in range(rows):
        line = np.linspace(grid[j * cols], grid[j * cols + cols - 1], 60)
        cv2.polylines(img, [fp(model.pixel_from_plane(line))], False, (0, 0, 255), 1, cv2.LINE_AA, S)
    for i in range(cols):
        line = np.linspace(grid[i], grid[(rows - 1) * cols + i], 60)
        cv2.polylines(img, [fp(model.pixel_from_plane(line))], False, (0, 0, 255), 1, cv2.LINE_AA, S)
    for c in fp(corners):
        cv2.circle(img, (int(c[0]), int(c[1])), 4 << S, (0, 200, 0), 1, cv2.LINE_AA, S)
    u = np.linspace(0.0, 1.0, 40)[:, None]
    z = model.pixel_from_base(u * np.array([0.0, 0.0, 20e-3]))
    x = model.pixel_from_base(u * np.array([10e-3, 0.0, 0.0]))
    cv2.polylines(img, [fp(z)], False, (255, 80, 0), 2, cv2.LINE_AA, S)
    cv2.polylines(img, [fp(x)], False, (0, 220, 255), 2, cv2.LINE_AA, S)
    b = fp(model.base_px)
    cv2.circle(img, (int(b[0]), int(b[1])), 6 << S, (255, 80, 0), 2, cv2.LINE_AA, S)
    return img
