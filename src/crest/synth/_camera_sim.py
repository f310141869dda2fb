"""A real camera for ``crest simulate``: ``[simulate.camera]`` in the simulate config.

```toml
[simulate.camera]
distance_mm = 400.0        # camera centre to the plane point at the image centre, along the optical axis
focal_px = 2667.0          # optional; default distance_mm / [camera] mm_per_px (the same scale at the image centre)
tilt_deg = [3.0, 0.0]      # rotation of the camera about its row (screen-horizontal) and column axes, about that point
k1 = -0.15                 # OpenCV distortion coefficients (k3 = 0)
k2 = 0.0
p1 = 0.0
p2 = 0.0
calibration = true         # write chessboard images and a contract-2 [camera]; false: a contract-1
                           # [camera] with base_px, base_direction_deg and the local mm_per_px at the base
views = 10                 # chessboard views for the lens (calibration/views/view-NN.png)
board_inner = [9, 6]       # inner corners per row and per column
board_square_mm = 10.0     # optional, the views' squares; default: the board (with its margin) spans ~40 % of the field's width
plane_square_mm = 16.0     # optional, the plane board's; default: the board spans 80 % of the rod, within 3/4 of the field
```

The frontal camera of ``[camera]`` (``mm_per_px``, ``base_px``, ``base_direction_deg``) places
the scene; the real camera looks at the plane point that camera shows at the image centre.
Every pixel is ray-cast: the board, its holes, the clamp and the pegs are evaluated where the
pixel's ray meets the rod's plane; the rod is a cylinder, each of 3 x 3 sub-samples per pixel
inside it when its ray passes within the radius of the centreline (exact for a locally
straight rod, whatever the tilt); chessboards are anti-aliased from the local pixel footprint.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.interpolate import RectBivariateSpline
from scipy.spatial import cKDTree

from ..schemas import CrestInputError
from ..vision._camera import Lens
from ._render import BOARD_BGR, CLAMP_BGR, HEIGHT, HOLE_BGR, PAINT_BGR, PEG_BGR, WIDTH, RenderOptions, _disc, composite_rod, finish

#: base frame -> the rod plane's frame (z_b, x_b, y_b): a proper rotation, the plane is its z = 0
_P = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
_GRID = 8  # px between the exact ray casts of a full-frame map (interpolated bicubically between)
_KEYS = {"distance_mm", "focal_px", "tilt_deg", "k1", "k2", "p1", "p2", "calibration", "views", "board_inner", "board_square_mm", "plane_square_mm"}


def _rot(axis: int, deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    R = np.eye(3)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


@dataclass
class CameraRig:
    """The simulated camera: ``X_cam = R X_base + t`` [m], its lens, and the chessboard settings."""

    lens: Lens
    R: np.ndarray
    t: np.ndarray
    scale_mm_per_px: float  # nominal (frontal) scale, for anti-aliasing widths
    calibration: bool
    views: int
    inner: tuple
    square_mm: float
    aim: np.ndarray  # base-frame point [m] at the image centre
    size: tuple = (WIDTH, HEIGHT)  # (width, height) px of the images
    plane_square_mm: float | None = None  # the plane board's squares (None: square_mm, the views')

    @property
    def centre(self) -> np.ndarray:
        return -self.R.T @ self.t

    def pixel_from_base(self, p) -> np.ndarray:
        p = np.asarray(p, float)
        return self.lens.project(p @ self.R.T + self.t)

    def rays(self, px):
        """Unit ray directions (..., 3) in the base frame of image pixels (..., 2)."""
        xy = self.lens.normalized(px)
        v = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1) @ self.R
        return v / np.linalg.norm(v, axis=-1, keepdims=True)

    def on_plane(self, px):
        """Base-frame points [m] (..., 3) where the rays of ``px`` meet the rod's plane ``y = 0``, and the rays."""
        v = self.rays(px)
        C = self.centre
        lam = -C[1] / v[..., 1]
        return C + lam[..., None] * v, v

    def _plane_maps(self, R, t):
        WIDTH, HEIGHT = self.size
        """``(a, b)`` full-frame maps [m] of the plane z = 0 of a frame F (``X_cam = R X_F + t``): spline-interpolated ray casts."""
        ys = np.arange(-_GRID, HEIGHT + 2 * _GRID, _GRID, dtype=float)
        xs = np.arange(-_GRID, WIDTH + 2 * _GRID, _GRID, dtype=float)
        g = np.stack(np.meshgrid(xs, ys), axis=-1)
        xy = self.lens.normalized(g)
        v = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1) @ R
        C = -R.T @ t
        lam = -C[2] / v[..., 2]
        P = C + lam[..., None] * v
        rows, cols = np.arange(HEIGHT, dtype=float), np.arange(WIDTH, dtype=float)
        out = []
        for k in (0, 1):
            sp = RectBivariateSpline(ys, xs, P[..., k], kx=3, ky=3)
            out.append((sp(rows, cols), sp(rows, cols, dx=1), sp(rows, cols, dy=1)))
        return out

    # -- rod images -------------------------------------------------------------------------

    def render_rod(self, diameter: float, centreline: np.ndarray, pegs=(), options: RenderOptions = RenderOptions(), seed: int = 0) -> np.ndarray:
        """BGR uint8 (HEIGHT, WIDTH, 3) image of the rod (centreline (M, 3) base frame [m]) through this camera."""
        rng = np.random.default_rng(seed)
        WIDTH, HEIGHT = self.size
        (zb, _, _), (xb, _, _) = self._plane_maps(self.R @ _P.T, self.t)  # F = (z_b, x_b, y_b)
        s = self.scale_mm_per_px * 1e-3  # m per px, for the anti-aliasing ramps
        img = np.empty((HEIGHT, WIDTH, 3), np.float32)
        img[:] = BOARD_BGR
        tex = cv2.resize(rng.normal(0, 1, (HEIGHT // 40 + 2, WIDTH // 40 + 2)).astype(np.float32), (WIDTH, HEIGHT), interpolation=cv2.INTER_CUBIC)
        img *= (1.0 + 0.03 * tex)[..., None]

        def blend(cov, colour):
            cov = np.clip(cov, 0.0, 1.0).astype(np.float32)[..., None]
            img[:] = img * (1 - cov) + colour.astype(np.float32) * cov

        pitch, rad = options.hole_pitch_mm * 1e-3, options.hole_radius_mm * 1e-3
        ox, oz = rng.uniform(0, pitch, 2)
        d = np.hypot(xb - ox - pitch * np.round((xb - ox) / pitch), zb - oz - pitch * np.round((zb - oz) / pitch))
        blend(0.5 - (d - rad) / s, HOLE_BGR)
        sd = np.maximum(np.abs(xb) - 8e-3, np.maximum(zb, -30e-3 - zb))  # the clamp: x in +-8 mm, z in [-30, 0] mm
        blend(0.5 - sd / s, CLAMP_BGR)
        for centre, radius in pegs:
            d = np.hypot(xb - centre[0], zb - centre[2])
            blend(0.5 - (d - radius) / s, PEG_BGR * 0.8)
            blend(0.5 - (d - 0.85 * radius) / s, PEG_BGR)
        if options.distractor:
            _disc(img, np.array([0.85 * WIDTH, 0.2 * HEIGHT]), 40.0, PAINT_BGR)
        self._rod(img, centreline, 0.5 * diameter, options.supersample)
        return finish(img, options, rng)

    def _rod(self, img, centreline, r: float, ss: int):
        px = self.pixel_from_base(centreline)
        band = np.zeros(img.shape[:2], np.uint8)
        depth = (centreline @ self.R.T + self.t)[:, 2]
        r_px = r * self.lens.K[0, 0] / depth.min() * 1.2
        S = 4
        cv2.polylines(band, [np.round(px * (1 << S)).astype(np.int32)], False, 255, int(np.ceil(2 * r_px + 6)), cv2.LINE_8, S)
        rows, cols = np.nonzero(band)
        if rows.size == 0:
            return
        sub = (np.arange(ss) + 0.5) / ss - 0.5
        su, sv = np.meshgrid(sub, sub)
        q = np.stack([(cols[:, None] + su.ravel()[None, :]).ravel(), (rows[:, None] + sv.ravel()[None, :]).ravel()], axis=1)
        P, v = self.on_plane(q)
        cl = centreline
        tree = cKDTree(cl[:, [0, 2]])
        _, i = tree.query(P[:, [0, 2]])
        tang = np.gradient(cl, axis=0)
        tang /= np.linalg.norm(tang, axis=1, keepdims=True)
        A, T = cl[i], tang[i]
        rel = P - A
        n = np.cross(T, v)
        dist = np.abs(np.einsum("ij,ij->i", rel, n)) / np.linalg.norm(n, axis=1)
        m = np.cross(np.array([0.0, 1.0, 0.0]), T)  # in-plane normal (+x for a rod along +z)
        cross = np.sign(np.einsum("ij,ij->i", rel, m)) * dist
        along = np.einsum("ij,ij->i", rel, T)
        last = len(cl) - 1
        outside_end = ((i == 0) & (along < 0)) | ((i == last) & (along > 0))
        inside = (dist <= r) & ~outside_end
        composite_rod(img, rows, cols, inside, np.clip(cross / r, -1, 1), ss)

    # -- chessboards -------------------------------------------------------------------------

    def render_board(self, R, t, options: RenderOptions, seed: int, square_mm: float | None = None) -> np.ndarray:
        """A chessboard (``inner`` corners, ``square_mm``, default the views') whose frame is ``X_cam = R X_board + t`` [m]."""
        rng = np.random.default_rng(seed)
        sq = (square_mm or self.square_mm) * 1e-3
        (a, ar, ac), (b, br, bc) = self._plane_maps(R, t)
        a, b = a / sq, b / sq
        ga, gb = np.hypot(ar, ac) / sq, np.hypot(br, bc) / sq  # squares per pixel
        cols, rows = self.inner

        def wave(u, g):
            k = np.round(u)
            return np.clip(2.0 * (u - k) * np.where(k % 2 == 0, 1.0, -1.0) / g, -1.0, 1.0)

        def box(u, g, lo, hi):  # anti-aliased indicator of lo <= u <= hi
            return np.clip(np.minimum(u - lo, hi - u) / g + 0.5, 0.0, 1.0)

        # the outer squares' parity right up to their outer edge (no transition there)
        chess = 0.5 + 0.5 * wave(np.clip(a, -0.5, cols - 0.5), ga) * wave(np.clip(b, -0.5, rows - 0.5), gb)
        squares = box(a, ga, -1.0, cols) * box(b, gb, -1.0, rows)
        margin = box(a, ga, -2.0, cols + 1.0) * box(b, gb, -2.0, rows + 1.0)
        val = margin * (squares * chess + (1 - squares)) + (1 - margin) * 0.35
        img = (25.0 + 200.0 * val).astype(np.float32)[..., None]  # 8-bit grey, as many lab cameras give
        opts = RenderOptions(noise=min(options.noise, 2.0), blur_px=max(options.blur_px, 0.6), light_gradient=options.light_gradient)
        return finish(img, opts, rng)

    def plane_board_pose(self, centre_base):
        """Pose of the plane board (``plane_square_mm``) lying in the rod's plane, centred at ``centre_base`` [m]: board axes along z_b, x_b."""
        cols, rows = self.inner
        sq = (self.plane_square_mm or self.square_mm) * 1e-3
        o = np.asarray(centre_base, float) - (0.5 * (cols - 1) * sq) * np.array([0.0, 0.0, 1.0]) - (0.5 * (rows - 1) * sq) * np.array([1.0, 0.0, 0.0])
        Rb = self.R @ _P.T  # board (u, w, n) = (z_b, x_b, y_b)
        return Rb, self.R @ o + self.t

    def view_poses(self, seed: int):
        """``views`` board poses across the image, tilted 15-40 deg, every corner inside the frame."""
        rng = np.random.default_rng(seed)
        cols, rows = self.inner
        sq = self.square_mm * 1e-3
        K = self.lens.K
        WIDTH, HEIGHT = self.size
        D = float(np.linalg.norm(self.centre - self.aim))
        targets = [(0.5, 0.5), (0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75), (0.5, 0.25), (0.5, 0.75), (0.25, 0.5), (0.75, 0.5)]
        poses = []
        grow = 1.0  # each pose that does not fit moves the next draw farther away
        for i in range(self.views * 30):
            if len(poses) == self.views:
                break
            tx, ty = targets[len(poses) % len(targets)]
            ang = rng.uniform(15.0, 40.0) * rng.choice([-1, 1])
            phi = rng.uniform(0, np.pi)
            axis = np.array([np.cos(phi), np.sin(phi), 0.0])
            Rv, _ = cv2.Rodrigues(axis * np.deg2rad(ang))
            Rv = Rv @ _rot(2, rng.uniform(-20, 20))
            Z = D * rng.uniform(0.75, 1.05) * grow
            grow *= 1.04
            c = np.array([((tx + rng.uniform(-0.05, 0.05)) * WIDTH - K[0, 2]) / K[0, 0] * Z, ((ty + rng.uniform(-0.05, 0.05)) * HEIGHT - K[1, 2]) / K[1, 1] * Z, Z])
            mid = np.array([0.5 * (cols - 1) * sq, 0.5 * (rows - 1) * sq, 0.0])
            tv = c - Rv @ mid
            ext = np.array([[-2, -2], [cols + 1, -2], [cols + 1, rows + 1], [-2, rows + 1]], float) * sq
            corners = np.concatenate([ext, np.zeros((4, 1))], axis=1) @ Rv.T + tv
            if np.any(corners[:, 2] <= 0):
                continue
            px = self.lens.project(corners)
            if px[:, 0].min() < 5 or px[:, 1].min() < 5 or px[:, 0].max() > WIDTH - 6 or px[:, 1].max() > HEIGHT - 6:
                continue
            poses.append((Rv, tv))
            grow = 1.0
        return poses


def rig_for(cfg, file=None) -> CameraRig | None:
    """The :class:`CameraRig` of ``cfg``'s ``[simulate.camera]`` (validated), or None without one."""
    from ..schemas._config import _check_keys, _num, _vec

    file = file or cfg.path
    sim = cfg.raw.get("simulate")
    if sim is None:
        return None
    if not isinstance(sim, dict) or set(sim) - {"camera"}:
        raise CrestInputError(file, "must hold only the table [simulate.camera]", field="[simulate]")
    t = sim.get("camera")
    if t is None:
        return None
    sec = "simulate.camera"
    if not isinstance(t, dict):
        raise CrestInputError(file, "must be a table", field=f"[{sec}]")
    _check_keys(file, sec, t, _KEYS)
    cam = cfg.camera
    if cam.mm_per_px is None:
        raise CrestInputError(file, "crest simulate places the scene with the frontal scale: give [camera] mm_per_px", field="[camera] mm_per_px")
    D = _num(file, sec, "distance_mm", t.get("distance_mm", 400.0), positive=True) * 1e-3
    f = _num(file, sec, "focal_px", t["focal_px"], positive=True) if "focal_px" in t else D * 1e3 / cam.mm_per_px
    tilt = _vec(file, sec, "tilt_deg", t.get("tilt_deg", [0.0, 0.0]), 2)
    if max(abs(v) for v in tilt) >= 60:
        raise CrestInputError(file, "must be within +-60 deg", field=f"[{sec}] tilt_deg")
    dist = np.array([_num(file, sec, k, t.get(k, 0.0)) for k in ("k1", "k2", "p1", "p2")] + [0.0])
    calib = t.get("calibration", True)
    if not isinstance(calib, bool):
        raise CrestInputError(file, f"must be true or false, got {calib!r}", field=f"[{sec}] calibration")
    views = t.get("views", 10)
    if isinstance(views, bool) or not isinstance(views, int) or not 0 <= views <= 50:
        raise CrestInputError(file, f"must be an integer from 0 to 50, got {views!r}", field=f"[{sec}] views")
    inner = t.get("board_inner", [9, 6])
    if not (isinstance(inner, list) and len(inner) == 2 and all(isinstance(v, int) and not isinstance(v, bool) and v >= 3 for v in inner)):
        raise CrestInputError(file, f"must be two integers of at least 3, got {inner!r}", field=f"[{sec}] board_inner")
    sq = t.get("board_square_mm")
    sq = _num(file, sec, "board_square_mm", sq, positive=True) if sq is not None else round(2 * 0.4 * WIDTH * cam.mm_per_px / (inner[0] + 3)) / 2
    psq = t.get("plane_square_mm")
    if psq is not None:
        psq = _num(file, sec, "plane_square_mm", psq, positive=True)
    else:  # as large as the rod (80 % of it), within three quarters of the field
        fw, fh = WIDTH * cam.mm_per_px, HEIGHT * cam.mm_per_px
        psq = round(2 * min(0.8 * cfg.rod.length * 1e3 / (inner[0] + 1), 0.75 * fh / (inner[1] + 3), 0.75 * fw / (inner[0] + 3))) / 2
    rig = make_rig(cam, D, f, tilt, dist, calibration=calib, views=views, inner=tuple(inner), square_mm=float(sq))
    rig.plane_square_mm = float(psq)
    return rig


def make_rig(cam, distance: float, focal_px: float, tilt_deg=(0.0, 0.0), dist=(0.0, 0.0, 0.0, 0.0, 0.0), *, calibration=True, views=10, inner=(9, 6), square_mm=10.0, size=(WIDTH, HEIGHT)) -> CameraRig:
    """The real camera that replaces the frontal ``cam`` (a CameraConfig): it looks at the plane point
    ``cam`` shows at the centre of a ``size`` image, from ``distance`` [m] along its optical axis,
    turned ``tilt_deg`` about its row and column axes; principal point at the image centre."""
    from ..schemas import base_from_pixel

    w, h = size
    K = np.array([[focal_px, 0.0, (w - 1) / 2], [0.0, focal_px, (h - 1) / 2], [0.0, 0.0, 1.0]])
    # the frontal camera: rows of R0 are the camera axes (col, row, forward) in the base frame
    th = np.deg2rad(cam.base_direction_deg)
    R0 = np.array([[-np.sin(th), 0.0, np.cos(th)], [-np.cos(th), 0.0, -np.sin(th)], [0.0, -1.0, 0.0]])
    aim = base_from_pixel(cam, np.array([(w - 1) / 2, (h - 1) / 2]))
    R = _rot(0, tilt_deg[0]) @ _rot(1, tilt_deg[1]) @ R0
    C = aim - distance * R[2]  # on the optical axis, `distance` before the aim point
    return CameraRig(Lens(K, np.asarray(dist, float)), R, -R @ C, cam.mm_per_px, calibration, views, tuple(inner), float(square_mm), aim, tuple(size))


def toml_text(data: dict) -> str:
    """``data`` (tables of scalars, lists and sub-tables) as TOML."""

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        raise TypeError(f"cannot write {v!r} as TOML")

    lines = [f"{k} = {val(v)}" for k, v in data.items() if not isinstance(v, dict)]

    def table(name, t):
        lines.append("")
        lines.append(f"[{name}]")
        lines.extend(f"{k} = {val(v)}" for k, v in t.items() if not isinstance(v, dict))
        for k, v in t.items():
            if isinstance(v, dict):
                table(f"{name}.{k}", v)

    for k, v in data.items():
        if isinstance(v, dict):
            table(k, v)
    return "\n".join(lines) + "\n"


def dataset_config(cfg, rig: CameraRig, base_dir_px) -> dict:
    """The crest.toml a lab would write for images from ``rig``: the base pixel as photographed, and
    either the chessboards (contract 2) or the local scale at the base as ``mm_per_px`` (contract 1)."""
    data = {k: v for k, v in cfg.raw.items() if k != "simulate"}
    b = rig.pixel_from_base(np.zeros(3))
    e = rig.pixel_from_base(np.array([0.0, 0.0, 1e-5])) - b
    cam = {"base_px": [float(b[0]), float(b[1])], "base_direction_deg": float(np.degrees(np.arctan2(-e[1], e[0])))}
    if rig.calibration:
        data["contract"] = 2
        if rig.views:
            cam["calibration_images"] = "calibration/views/*.png"
        cam["plane"] = {"image": "calibration/plane.png", "inner_corners": list(rig.inner), "square_mm": rig.plane_square_mm or rig.square_mm}
    else:
        x = rig.pixel_from_base(np.array([1e-5, 0.0, 0.0])) - b
        cam = {"mm_per_px": float(np.sqrt(1e-10 / abs(e[0] * x[1] - e[1] * x[0])) * 1e3), **cam}
    data["camera"] = cam
    return data


def write_calibration_images(stage, cfg, rig: CameraRig, options: RenderOptions, seed: int, encode) -> None:
    """``calibration/plane.png`` (the board in the rod's plane, near the rod) and ``calibration/views/view-NN.png``."""
    d = stage / "calibration"
    (d / "views").mkdir(parents=True, exist_ok=True)
    Rb, tb = rig.plane_board_pose(np.array([float(rig.aim[0]), 0.0, float(rig.aim[2])]))  # centred on the image
    (d / "plane.png").write_bytes(encode(rig.render_board(Rb, tb, options, seed, rig.plane_square_mm)))
    for k, (Rv, tv) in enumerate(rig.view_poses(seed), start=1):
        (d / "views" / f"view-{k:02d}.png").write_bytes(encode(rig.render_board(Rv, tv, options, seed + k)))


__all__ = ["CameraRig", "dataset_config", "make_rig", "rig_for", "toml_text", "write_calibration_images"]
