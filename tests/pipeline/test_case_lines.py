"""One clean per-case line from ``crest estimate`` for every kind: the case id once, then the
method, every load with its one-sigma errors, the base force and moment, the fit's RMS; the
numbers are the estimates.parquet's, rounded as printed."""

import re

import numpy as np
import pandas as pd

from crest.pipeline.calibrate import calibrate
from crest.pipeline.estimate import estimate
from _support.sample import copy_sample

NUM = r"(-?\d+\.\d+)"
LOAD = rf"{NUM}±{NUM} N at {NUM}±{NUM} mm"
LINE = re.compile(rf"^estimate: (?P<case>[\w.-]+): (?P<method>\w+): (?P<loads>{LOAD}(?:, {LOAD})*); \|n0\| {NUM}±{NUM} N, \|m0\| {NUM} N mm; rms {NUM} mm$")


def _lines(text):
    return {m["case"]: m for m in map(LINE.match, text.splitlines()) if m}


def _check(line, est, case):
    """Every number on the line is the Parquet's value at the printed precision (half a unit)."""
    e = est[est["case"] == case]
    loads = e[e["load"] > 0].sort_values("load")
    base = e[e["load"] == 0].iloc[0]
    got = [float(v) for v in re.findall(NUM, line.group("loads"))]
    want = []
    for r in loads.itertuples():
        want += [r.magnitude_N, r.magnitude_std_N, r.s_mm, r.s_std_mm]
    assert len(got) == len(want) == 4 * len(loads)
    for g, w, d in zip(got, want, [3, 3, 1, 1] * len(loads)):
        assert abs(g - w) <= 0.5 * 10**-d + 1e-12
    tail = [float(v) for v in re.findall(NUM, line.string[line.end("loads"):])]
    m0 = float(np.linalg.norm(base[["mx_Nmm", "my_Nmm", "mz_Nmm"]].to_numpy(float)))
    for g, w, d in zip(tail, [base["magnitude_N"], base["magnitude_std_N"], m0, base["rms_mm"]], [3, 3, 1, 3]):
        assert abs(g - w) <= 0.5 * 10**-d + 1e-12


def test_rod_line_names_the_case_once(tmp_path, capsys):
    ds = copy_sample("rod-200", tmp_path / "rod-200")
    estimate(ds, method="dirac")
    err = capsys.readouterr().err
    lines = _lines(err)
    est = pd.read_parquet(ds / "crest-out" / "estimates.parquet")
    assert set(lines) == set(est["case"])
    for case, line in lines.items():
        assert line.string.count(case) == 1, line.string  # was "estimate: double-02: double-02: dirac: ..."
        assert line["method"] == "dirac"
        _check(line, est, case)
    assert len(re.findall(LOAD, lines["double-02"].group("loads"))) == 2


def test_tendon_line_in_the_same_style(tmp_path, capsys):
    ds = copy_sample("tendon-1dof", tmp_path / "tendon-1dof")
    calibrate(ds)
    capsys.readouterr()
    estimate(ds)
    err = capsys.readouterr().err
    lines = _lines(err)
    est = pd.read_parquet(ds / "crest-out" / "estimates.parquet")
    assert set(lines) == set(est["case"])  # every estimated case has its line (there was none)
    for case, line in lines.items():
        assert line.string.count(case) == 1 and line["method"] == "gaussian"
        _check(line, est, case)
    assert len(re.findall(LOAD, lines["double-in-01"].group("loads"))) == 2
