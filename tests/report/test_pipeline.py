"""crest report / crest reproduce end to end: numbers in the HTML are the Parquet's, bad input, CLI."""

import math
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from crest.report._html import fmt_number
from _support.sample import copy_sample
from ._html_rows import parse


def test_html_numbers_equal_the_parquet(reported_dataset):
    ds, out = reported_dataset
    est = pd.read_parquet(out / "estimates.parquet")
    tables = parse(out / "report" / "index.html")
    seen = 0
    for name, K in (("single_load", 1), ("multi_load", 2)):
        for row in tables[name]:
            case = row["case"][3]
            e = est[est["case"] == case].set_index("load")
            exact = {"rms_dirac_mm": (e.loc[0, "rms_mm"], None), "magnitude_dirac_N": (e.loc[0, "magnitude_N"], e.loc[0, "magnitude_std_N"])}
            order = e[e.index > 0].sort_values("s_mm")
            for k, (_, r) in enumerate(order.iterrows(), start=1):
                tag = "" if K == 1 else str(k)
                exact[f"s{tag}_dirac_mm"] = (r["s_mm"], r["s_std_mm"])
            for col, (v, sd) in exact.items():
                c = row[col]
                assert float(c[1]) == v  # full precision in data-value: exactly the Parquet's float
                digits = 1 if col.startswith("s") else 3
                shown = fmt_number(v, digits) + (f" ± {fmt_number(sd, digits)}" if sd is not None else "")
                assert c[3] == shown
                if sd is not None:
                    assert float(c[2]) == sd
                seen += 1
    assert seen == 3 * 3 + 1  # 2 single cases x 3 + 1 double case x 4 cells
    # the CSV beside the page holds the same numbers
    csv = pd.read_csv(out / "report" / "single_load.csv")
    for _, r in csv.iterrows():
        e = est[(est["case"] == r["case"]) & (est["load"] == 1)].iloc[0]
        assert r["s_dirac_mm"] == pytest.approx(e["s_mm"], rel=1e-15)


def test_failures_and_hostile_text_shown_escaped(reported_dataset):
    ds, out = reported_dataset
    html = (out / "report" / "index.html").read_text(encoding="utf-8")
    assert "<script" not in html and "<img src=x" not in html and "<img src=y" not in html and "<b>" not in html
    assert "&lt;script&gt;document.title=&#x27;PWNED&#x27;&lt;/script&gt;" in html
    fails = pd.read_parquet(out / "failures.parquet")
    rows = parse(out / "report" / "index.html")["failures"]
    assert sorted((r["case"][3], r["stage"][3], r["reason"][3]) for r in rows) == sorted(map(tuple, fails[["case", "stage", "reason"]].astype(str).to_numpy()))
    assert any(r["case"][3] == "ghost-01" for r in rows)
    assert "sha256:" in html and "crest report rod-200" in html  # provenance footer


def _crest(*args, cwd=None):
    return subprocess.run([str(Path(sys.executable).with_name("crest")), *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=120)


def test_no_estimates_says_which_stage_to_run(tmp_path):

    ds = tmp_path / "ds"
    copy_sample(Path(__file__).resolve().parents[2] / "sample_data" / "rod-200", ds)
    r = _crest("report", ds)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "no estimates yet" in lines[0] and "crest segment" in lines[0] and "crest estimate" in lines[0]
    assert not (ds / "crest-out").exists()  # nothing written


def test_report_cli_exit_code_and_help(reported_dataset):
    ds, out = reported_dataset
    r = _crest("report", ds, "--out", out)
    assert r.returncode == 1  # the dataset has failures: reported, and the exit code says so
    assert "failure" in r.stderr and (out / "report" / "index.html").exists()
    footer = (out / "report" / "index.html").read_text(encoding="utf-8").split("<footer>")[1]
    assert f"<dt>command</dt><dd>crest report {ds} --out {out}</dd>" in footer  # the command that made it
    h = _crest("reproduce", "--help")
    assert h.returncode == 0 and "Example" in h.stdout


def test_reproduce_mechanics_matches_committed_csvs(tmp_path):
    """Regenerate the mechanics part and compare with reports/*.csv (the committed figures' data)."""
    committed = Path(__file__).resolve().parents[2] / "reports"
    if not (committed / "index.html").exists():
        pytest.skip("reports/ has not been generated in this checkout")
    from crest.benches.reproduce import reproduce

    reproduce(tmp_path / "rep", only=("mechanics",), jobs=1, command="test")
    for name in ("fig_3_2.csv", "fig_3_3.csv", "fig_3_5_3_6.csv"):
        new, old = pd.read_csv(tmp_path / "rep" / name), pd.read_csv(committed / name)
        assert list(new.columns) == list(old.columns) and len(new) == len(old)
        # deterministic computation (fixed-step RK4, same grids): equal up to the
        # 1e-9 relative wobble that BLAS/numba builds may introduce across machines
        for c in new.columns:
            assert new[c].to_numpy() == pytest.approx(old[c].to_numpy(), rel=1e-7, abs=1e-12), (name, c)


def assert_matches_committed(new, old, what):
    """One comparison row regenerated (``new``) against the committed CSV's (``old``)."""
    num = [c for c in old.index if c.endswith(("_mm", "_N")) and not (isinstance(old[c], float) and math.isnan(old[c]))]
    assert num, "no numbers to compare"
    # Same seeds (noise is seeded per case) and fixed-step solvers make the run
    # repeatable; what may move without a change of result is where the solvers stop
    # (their tolerances) and BLAS rounding.  So: an estimate must agree within 5 % of
    # its own standard deviation, a standard deviation and an RMS within 5 % / 1 %,
    # truth and published values exactly.  A changed result, or a stale reports/, fails.
    for c in num:
        std = c.replace("_crest_", "_crest_std_")
        if std != c and std in old.index and not math.isnan(old[std]):
            tol = dict(abs=0.05 * old[std])
        elif "_std_" in c:
            tol = dict(rel=0.05)
        elif c.startswith("rms_") and "_crest_" in c:
            tol = dict(rel=0.01)
        elif "_crest_" in c:
            tol = dict(rel=1e-3, abs=1e-6)  # no std given: a tight bound
        else:
            tol = dict(rel=1e-12, abs=1e-12)
        if c.startswith("d_"):  # crest - published: moves with the estimate
            base = c[2:].replace("_mm", "").replace("_N", "")
            partner = [k for k in old.index if k.startswith(base + "_crest_std")]
            tol = dict(abs=0.05 * old[partner[0]]) if partner else dict(rel=1e-3, abs=1e-6)
        assert new[c] == pytest.approx(old[c], **tol), (what, c, new[c], old[c])


def test_reproduce_rod_subset_matches_committed_csvs(tmp_path):
    """Two bench cases (Table 3.2 test 1, Table 3.3 test 2) through simulate -> segment -> estimate,
    both methods, against the committed reports/table_3_2.csv and table_3_3.csv rows."""
    committed = Path(__file__).resolve().parents[2] / "reports"
    if not (committed / "table_3_2.csv").exists():
        pytest.skip("reports/ has no rod bench tables in this checkout")
    from crest.benches.reproduce import _rod_task, rod_frames
    from crest.report._compare import rod_comparison

    r = _rod_task(tmp_path, 200, cases=("single-01", "double-02"))
    est, truth, cases, _, _ = rod_frames({200: r["dataset"]})
    for table, test in (("3.2", 1), ("3.3", 2)):
        new = rod_comparison(table, est, truth, cases).set_index("test").loc[test]
        old = pd.read_csv(committed / f"table_{table.replace('.', '_')}.csv").set_index("test").loc[test]
        assert_matches_committed(new, old, f"Table {table}")


def test_reproduce_tendon_subset_matches_committed_csvs(tmp_path):
    """Table 4.4 test 3 (2-DoF robot, with all calibration poses) against reports/table_4_4.csv."""
    committed = Path(__file__).resolve().parents[2] / "reports"
    if not (committed / "table_4_4.csv").exists():
        pytest.skip("reports/ has no tendon bench tables in this checkout")
    from crest.benches.reproduce import _tendon_task, read_inputs
    from crest.report._compare import tendon_comparison

    r = _tendon_task(tmp_path, "2dof", cases=["dof2-03"])
    # honest: the bench dataset does not carry the simulator's density, so the estimates use
    # what crest calibrate found (the manifest records the density the estimate used)
    from crest.engine import read_manifest
    from crest.schemas import load_config

    assert load_config(Path(r["dataset"]) / "crest.toml").robot.linear_density is None
    cal = pd.read_parquet(Path(r["dataset"]) / "crest-out" / "calibration.parquet").set_index("parameter")
    used = read_manifest(Path(r["dataset"]) / "crest-out")["stages"]["estimate"]["settings"]["linear_density"]
    assert used == pytest.approx(cal.loc["linear_density", "value"], rel=1e-12) and used != pytest.approx(0.252, rel=1e-6)
    inp = read_inputs(r["dataset"])
    new = tendon_comparison("4.4", inp.estimates, inp.truth, inp.cases).set_index(["test", "load"]).loc[(3, 1)]
    old = pd.read_csv(committed / "table_4_4.csv").set_index(["test", "load"]).loc[(3, 1)]
    assert_matches_committed(new, old, "Table 4.4")


def test_every_case_failed_reports_the_failures(tmp_path):

    from crest.engine import record_failures

    ds = tmp_path / "ds"
    copy_sample(Path(__file__).resolve().parents[2] / "sample_data" / "rod-200", ds)
    record_failures(ds / "crest-out", "estimate", [("single-01", "fit failed: singular"), ("single-05", "no rod & <found>")], inputs_digest="test")
    r = _crest("report", ds)
    assert r.returncode == 1 and "2 failure(s)" in r.stderr
    rows = parse(ds / "crest-out" / "report" / "index.html")["failures"]
    assert [(x["case"][3], x["reason"][3]) for x in rows] == [("single-01", "fit failed: singular"), ("single-05", "no rod & <found>")]


def test_reproduce_budget_leaves_out_a_slow_part(tmp_path):
    from crest.benches.reproduce import reproduce

    t = reproduce(tmp_path / "rep", only=("stiffness",), jobs=1, budget=2.0, command="test", log=lambda m: None)
    assert t["total (wall)"] < 60  # the stiffness run alone takes over a minute
    html = (tmp_path / "rep" / "index.html").read_text(encoding="utf-8")
    assert "left out: stopped: the run&#x27;s time budget was used up" in html
    run = pd.read_csv(tmp_path / "rep" / "run_time.csv").set_index("part")
    assert "time budget" in run.loc["stiffness", "status"]


def test_reproduce_cli_exit_code_says_a_part_was_left_out(tmp_path):
    # the page is written (and says so), but a run that did not reproduce what it was asked for
    # is not a success: exit 1 with one line naming the part
    r = _crest("reproduce", "--out", tmp_path / "rep", "--only", "stiffness", "--jobs", "1", "--budget", "2")
    assert r.returncode == 1, r.stderr
    assert (tmp_path / "rep" / "index.html").exists()
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("crest: 1 part(s) left out (stiffness: stopped: the run's time budget was used up)")
