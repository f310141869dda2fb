"""The real-camera bench (crest.benches.camera, benchmarks/bench_camera.py) at a reduced size:
one Table 3.2 case through a camera tilted 6 deg with barrel distortion (k1 = -0.15), calibrated from
five simulated views, against the frontal camera on the same case."""

from crest.benches.camera import run_bench


def test_tilted_distorted_camera_bench_matches_the_frontal_one(tmp_path):
    t = run_bench(tmp_path, {200: ["single-01"]}, [(6.0, -0.15)], views=5).set_index("camera")
    front, cam = t.loc["frontal"], t.loc["tilt 6 deg, k1 -0.15"]
    assert front["loads"] == cam["loads"] == 1 and cam["refused"] == 0
    assert cam["reproj_px"] < 0.1 and cam["plane_px"] < 0.1
    # within 1.2x the frontal camera's errors, or the frontal camera's own scatter (one load)
    assert cam["s_err_mm"] <= max(1.2 * front["s_err_mm"], front["s_err_mm"] + 0.3), (front, cam)
    assert cam["F_err_pct"] <= max(1.2 * front["F_err_pct"], front["F_err_pct"] + 0.6), (front, cam)
    assert cam["t_calibrate_s"] < 10.0
