"""crest.report core: known solutions of section 3.1, table layout, pairing, means, HTML escaping."""

import re
from html.parser import HTMLParser

import numpy as np
import pandas as pd
import pytest

from crest.mechanics import point_load_sensitivities
from crest.report import (
    Page,
    Section,
    Table,
    Text,
    axial_ambiguity_table,
    error_summary,
    iter_tables,
    load_pairs,
    published,
    quoted_mean,
    render_html,
    rod_tables,
    sine_rms_table,
    table_csvs,
    tendon_table,
    tip_sensitivities,
    unit_rod,
)


def test_sine_rms_is_eq_3_4_plus_timoshenko_shear():
    # pinned-pinned sine load: Euler-Bernoulli (eq. 3.4) plus the exact Timoshenko shear
    # term EI w^2/(GA) is the linear solution of the shearable rod; the slope is kept at
    # 1e-4 rad (nonlinearity ~1e-8) and RK4 at 192 steps resolves N <= 8 to ~1e-4 of the
    # shear term, so 1 % of it (plus 1e-7) is a safe bound that still sees a missing term.
    t = sine_rms_table(harmonics=(1, 3, 8))
    np.testing.assert_allclose(t["rel_diff"], t["timoshenko_shear"], rtol=1e-2, atol=1e-7)
    # and eq. 3.4 itself: RMS = A / (sqrt 2 EI w^4) with A = 16 pi^4, N = 1 -> 16/sqrt 2 m
    assert t["eq_3_4_rms_m"].iloc[0] == pytest.approx(16 / np.sqrt(2), rel=1e-12)


def test_axial_ambiguity_table(rod200):
    tb, s, shapes = axial_ambiguity_table(rod200, axial=(0.0, 0.35))
    ref, other = tb.iloc[0], tb.iloc[1]
    assert ref["Fn_N"] == 1.0 and ref["max_shape_diff_m"] == 0.0
    # the tip is matched by construction (brentq to 1e-12 N); the rest of the shape
    # stays within 10 um (the mechanics test's 0.01 mm) while |F| differs by > 5 %
    assert abs(shapes[0.35][-1, 0] - shapes[0.0][-1, 0]) < 1e-9
    assert other["max_shape_diff_m"] < 1e-5
    assert other["magnitude_N"] - 1.0 > 0.05 and other["angle_deg"] > 18


def test_tip_sensitivities_match_eq_3_6_when_linear():
    # F = 0.01 N on L = 1, EI = 1: delta/L < 0.4 %, nonlinear terms ~ 1e-5; central
    # differences with h = 1e-4 err by ~h^2: 5e-4 relative holds with margin
    rod = unit_rod()
    mu = np.array([0.3, 0.6, 0.95])
    dF, dmu = tip_sensitivities(rod, 0.01, mu)
    lF, lmu = point_load_sensitivities(0.01, mu, rod.L, rod.EI)
    np.testing.assert_allclose(dF, lF, rtol=5e-4)
    np.testing.assert_allclose(dmu, lmu, rtol=5e-4)


def _est(rows):
    cols = ["case", "method", "load", "s_mm", "magnitude_N", "fx_N", "fy_N", "fz_N", "s_std_mm", "magnitude_std_N", "rms_mm", "converged"]
    return pd.DataFrame([dict(zip(cols, r)) for r in rows], columns=cols)


@pytest.fixture
def frames():
    truth = pd.DataFrame({"case": ["a", "a", "b", "b", "b"], "load": [1, 0, 2, 1, 0], "s_mm": [67.0, np.nan, 194.0, 67.0, np.nan], "magnitude_N": [4.0, 4.0, 1.0, 8.0, 8.6]})
    est = _est([
        ("a", "dirac", 0, np.nan, 4.2, 0, 0, 0, np.nan, 0.1, 0.01, True),
        ("a", "dirac", 1, 65.0, 4.2, 0, 0, 0, 0.5, 0.1, 0.01, True),
        ("b", "dirac", 0, np.nan, 9.0, 0, 0, 0, np.nan, 0.2, 0.02, True),
        ("b", "dirac", 1, 197.0, 1.1, 0, 0, 0, 2.0, 0.3, 0.02, True),  # listed first but lies near the second true load
        ("b", "dirac", 2, 62.0, 8.0, 0, 0, 0, 1.0, 0.2, 0.02, True),
        ("a", "fourier", 0, np.nan, 5.0, 0, 0, 0, np.nan, 0.4, 0.03, True),
        ("a", "fourier", 1, 60.0, 5.1, 0, 0, 0, 3.0, 0.5, 0.03, True),
    ])
    cases = pd.DataFrame({"case": ["b", "a"], "role": ["test", "test"], "note": ["<script>alert(1)</script>", "plain"]})
    return est, truth, cases


def test_pairs_by_location_and_tables_in_dissertation_layout(frames):
    est, truth, cases = frames
    p = load_pairs(est, truth)
    b = p[(p["case"] == "b") & (p["method"] == "dirac") & (p["load"] > 0)].set_index("load")
    assert b.loc[1, "s_mm"] == 62.0 and b.loc[2, "s_mm"] == 197.0  # paired by arc length, not by index
    tabs = rod_tables(est, truth, cases)
    single, multi = tabs["single"], tabs["multi"]
    assert list(single["case"]) == ["a"] and list(multi["case"]) == ["b"]
    assert list(single.columns[:2]) == ["case", "note"]  # cases.csv extras carried, in cases.csv order
    assert single.loc[0, "s_fourier_mm"] == 60.0 and single.loc[0, "s_dirac_mm"] == 65.0 and single.loc[0, "s_true_mm"] == 67.0
    assert single.loc[0, "magnitude_fourier_N"] == 5.0  # the resultant (load 0), as in section 3.2.2
    assert multi.loc[0, "s1_dirac_mm"] == 62.0 and multi.loc[0, "s2_dirac_mm"] == 197.0 and multi.loc[0, "s2_dirac_std_mm"] == 2.0
    assert multi.loc[0, "magnitude_true_N"] == 8.6 and multi.loc[0, "magnitude_dirac_N"] == 9.0
    assert np.isnan(multi.loc[0, "rms_fourier_mm"])  # no Fourier fit of b


def test_error_summary_means(frames):
    est, truth, _ = frames
    s = error_summary(est, truth, base_force=True).set_index("method")
    # dirac: |65-67|, |62-67|, |197-194| -> 10/3 mm; base force |4.2-4| and |9-8.6| -> 0.3 N
    assert s.loc["dirac", "location_error_mm"] == pytest.approx(10 / 3)
    assert s.loc["dirac", "magnitude_error_N"] == pytest.approx(0.3)
    assert s.loc["fourier", "location_error_mm"] == pytest.approx(7.0)
    per_load = error_summary(est, truth, base_force=False).set_index("method")
    # per load: |4.2-4|, |8-8|, |1.1-1| -> 0.1 N
    assert per_load.loc["dirac", "magnitude_error_N"] == pytest.approx(0.1)


def test_tendon_table_one_row_per_load(frames):
    est, truth, cases = frames
    t = tendon_table(est[est["method"] == "dirac"], truth, cases)
    assert list(zip(t["case"], t["load"])) == [("b", 1), ("b", 2), ("a", 1)]
    assert list(t["s_dirac_mm"]) == [62.0, 197.0, 65.0]


class _Cells(HTMLParser):
    def __init__(self):
        super().__init__()
        self.cells, self.tags = [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        if tag == "td":
            self.cells.append(dict(attrs))


def test_html_escapes_every_user_string_and_keeps_exact_numbers(frames):
    est, truth, cases = frames
    tabs = rod_tables(est, truth, cases)
    hostile = '<img src=x onerror="alert(2)">'
    page = Page(title=f"t {hostile}", intro=[Text(hostile)], sections=[Section(hostile, [Table("multi", tabs["multi"], hostile, pm={"s2_dirac_mm": "s2_dirac_std_mm"})])], provenance={"command": hostile})
    html = render_html(page)
    assert "<script>" not in html and "<img" not in html and "onerror=\"" not in html
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html
    parser = _Cells()
    parser.feed(html)
    assert set(parser.tags) <= {"html", "head", "meta", "title", "style", "body", "main", "h1", "p", "section", "h2", "div", "table", "caption", "thead", "tr", "th", "tbody", "td", "footer", "dl", "dt", "dd"}
    by_col = {c["data-col"]: c for c in parser.cells}
    assert float(by_col["s2_dirac_mm"]["data-value"]) == 197.0 and float(by_col["s2_dirac_mm"]["data-std"]) == 2.0
    assert re.search(r">197\.000 ± 2\.000<", html)
    assert table_csvs(page)["multi.csv"].splitlines()[0].startswith("case,note,rms_fourier_mm,rms_dirac_mm,s1_true_mm")


def test_published_transcription_matches_the_quoted_means():
    # the text's means, recomputed from the transcribed tables, to the text's rounding
    # (integers for mm in 3.2/3.3, two decimals for N): catches a mistyped cell.
    t32, t33 = published("table_3_2"), published("table_3_3")
    assert len(t32) == 18 and len(t33) == 6
    for m in ("fourier", "dirac"):
        loc = (t32[f"s_{m}_mm"] - t32["s_true_mm"]).abs().mean()
        mag = (t32[f"magnitude_{m}_N"] - t32["magnitude_true_N"]).abs().mean()
        assert abs(loc - quoted_mean("3.2", m, "location")) <= 0.5
        assert abs(mag - quoted_mean("3.2", m, "magnitude")) <= 0.005 + 1e-9 + 1e-9
        loc = pd.concat([(t33[f"s{k}_{m}_mm"] - t33[f"s{k}_true_mm"]).abs() for k in (1, 2)]).mean()
        mag = (t33[f"magnitude_{m}_N"] - t33["magnitude_true_N"]).abs().mean()
        assert abs(loc - quoted_mean("3.3", m, "location")) <= 0.5
        assert abs(mag - quoted_mean("3.3", m, "magnitude")) <= 0.005 + 1e-9 + 1e-9
    t44 = published("table_4_4")
    assert abs((t44["magnitude_est_N"] - t44["magnitude_true_N"]).abs().mean() - quoted_mean("4.4", "gaussian", "magnitude")) <= 0.005 + 1e-9 + 1e-9
    assert abs(10 * (t44["s_est_cm"] - t44["s_true_cm"]).abs().mean() - quoted_mean("4.4", "gaussian", "location")) <= 0.05
    t42 = published("table_4_2")
    assert abs((t42["magnitude_est_N"] - t42["magnitude_true_N"]).abs().mean() - quoted_mean("4.2", "gaussian", "magnitude")) <= 0.005 + 1e-9 + 1e-9
    # Table 4.2's location mean (1.98 cm) and Table 4.3's means (0.61 N, 4.19 cm) do not
    # reproduce the text's 2.7 cm, 0.51 N and 2.64 cm from the printed rows: the source
    # disagrees with itself there; the reproduce page shows both numbers.


def test_tendon_dataset_page_with_projection_figures(frames, tmp_path):
    from crest.report import ReportInputs, dataset_page, save_png

    est, truth, cases = frames
    est = est[est["method"] == "dirac"].assign(method="gaussian")
    s = np.linspace(0, 200, 9)
    shapes = pd.concat([pd.DataFrame({"case": c, "point": range(9), "s_mm": s, "x_mm": 0.001 * s**2, "y_mm": 0.0, "z_mm": s}) for c in ("a", "b")])
    cases = cases.assign(actuation_cm=[5.0, -11.5])
    page, figs = dataset_page(ReportInputs(kind="tendon-tracker", name="t", length_mm=200.0, estimates=est, shapes=shapes, truth=truth, cases=cases))
    tables = {t.name: t for t in iter_tables(page)}
    loads = tables["loads"].df
    assert list(loads.columns[:4]) == ["case", "note", "actuation_cm", "load"]  # cases.csv columns carried
    assert list(zip(loads["case"], loads["load"], loads["actuation_cm"])) == [("b", 1, 5.0), ("b", 2, 5.0), ("a", 1, -11.5)]
    # per-load magnitude errors for tendon robots: |8-8|, |1.1-1|, |4.2-4| -> 0.1 N
    assert tables["summary"].df["magnitude_error_N"].iloc[0] == pytest.approx(0.1)
    # the base wrench of every case (these frames predate contract 2: no moment columns)
    bw = tables["base_wrench"].df
    assert list(bw["case"]) == ["b", "a"] and list(bw["magnitude_N"]) == [9.0, 4.2] and bw["moment_Nmm"].isna().all()
    assert set(figs) == {"case-a.png", "case-b.png"}
    fig = figs["case-b.png"]()
    assert [a.get_ylabel() for a in fig.axes] == ["x [mm]", "y [mm]"]  # two 2-D projections (was one 3-D view)
    w, h = save_png(fig, tmp_path / "b.png")
    assert w >= 900 and h > 250 and (tmp_path / "b.png").stat().st_size > 5000  # was 448 x 352
