"""``crest reproduce``: the dissertation's results regenerated and set beside the published numbers.

Parts (each can be left out with ``only=``):

* ``mechanics`` -- Figs. 3.2, 3.3, 3.5/3.6: the Cosserat model against the linear
  theory of section 3.1 (computed here, no dataset);
* ``rod`` -- Tables 3.2/3.3: the virtual bench (:mod:`crest.benches.rod`) through
  ``crest simulate`` -> ``segment`` -> ``estimate`` with both Fourier and Dirac;
* ``tendon`` -- Tables 4.2-4.4: :mod:`crest.benches.tendon` through
  ``simulate`` -> ``ingest`` -> ``calibrate`` -> ``estimate``;
* ``stiffness`` -- Fig. 2.6: the stiffness-control experiment in closed-loop simulation.

Bench parts run in ``jobs`` worker processes in a scratch folder (stopped and left out
when a time ``budget`` runs out); the report
(``OUT/index.html``, PNGs, a CSV per table) is built beside ``OUT`` and renamed into
place.  A part whose stage is not installed, or which fails, is left out and the page
says why.
"""

from __future__ import annotations

import hashlib
import shutil
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np
import pandas as pd

from ..pipeline.report import provenance, read_inputs, write_page
from ..report import Figure, Page, ReportInputs, Section, Table, Text, published, source
from ..report._compare import mean_error_comparison, rod_comparison, tendon_comparison
from ..report._dataset import case_figure_maker, figure_contents, method_name, with_method

PARTS = ("mechanics", "rod", "tendon", "stiffness")
ROD_METHODS = ("fourier", "dirac")
_QUIET = lambda m: None  # noqa: E731

SYNTHETIC_NOTE = (
    "Bench numbers come from synthetic data. crest simulate solves the Cosserat rod (or tendon robot) under the "
    "published ground-truth loads and renders camera images (or tracker readings) with seeded noise; crest then "
    "segments and estimates from those files alone, exactly as it would from lab data. This shows that the whole "
    "pipeline recovers known loads on the dissertation's load cases, with honest uncertainties, and how large the "
    "errors are from image noise, extraction and the ill-posedness of the problem. It does not show accuracy on "
    "real rods: the model that made the data is the model that fits it (no peg friction, ideal clamp, exact E and "
    "geometry, no lighting or lens effects beyond the simulated ones), so crest's errors here are expected to be "
    "smaller than the published ones, which come from photographs of real rods and tracker data of real robots. "
    "A crest error larger than the published one would point to a pipeline problem; a smaller one is not "
    "evidence of beating the dissertation."
)


# ----------------------------------------------------------------- bench tasks (worker processes)


def _timed(fn, *args):
    t = time.perf_counter()
    try:
        out = fn(*args)
        return {"ok": True, "seconds": time.perf_counter() - t, **(out or {})}
    except Exception as e:  # a failed part is reported on the page, never stops the others
        return {"ok": False, "seconds": time.perf_counter() - t, "reason": f"{type(e).__name__}: {e}", "trace": traceback.format_exc(limit=3)}


def _stages(dataset: Path, out: Path, **options):
    """Every stage before the report (``crest run``'s order and signature handling)."""
    from ..engine import QUIET
    from ..pipeline.run import run

    run(dataset, out, upto="report", verbosity=QUIET, echo=_QUIET, **options)


def _rod_task(work: Path, L_mm: int, cases=None):
    """The rod bench of one length (``cases``: a subset of its case ids; the images of a
    case do not depend on which others are simulated: the noise is seeded per case)."""
    from ..pipeline.simulate import simulate
    from .rod import write_bench

    inputs = write_bench(work / "inputs")[L_mm]
    loads = inputs / "LOADS.csv"
    if cases is not None:
        df = pd.read_csv(loads)
        df[df["case"].isin(list(cases))].to_csv(loads, index=False)
    ds = work / f"rod-{L_mm}"
    simulate(loads, inputs / "crest.toml", ds, log=_QUIET, overwrite=True)
    for m in ROD_METHODS:
        _stages(ds, ds / f"out-{m}", method=m)
    return {"dataset": str(ds)}


def _tendon_task(work: Path, robot: str, cases=None):
    """The tendon bench of one robot (``cases``: a subset of its test cases; the
    calibration poses are always kept, so the calibration is the full run's)."""
    from .tendon import simulate_bench

    ds = simulate_bench(work / f"inputs-{robot}", robot, work / f"tendon-{robot}", log=_QUIET, only=cases)
    _stages(ds, ds / "crest-out")  # the density from crest calibrate: the dataset does not carry it
    return {"dataset": str(ds)}


def _stiffness_task(work: Path):
    from ..pipeline.stiffness import StiffnessOptions, stiffness_experiment

    out = work / "stiffness"
    stiffness_experiment(None, out, StiffnessOptions(), log=_QUIET)
    return {"dataset": str(out)}


def _tasks(parts):
    t = []
    if "stiffness" in parts:
        t.append(("stiffness", _stiffness_task, ()))
    if "tendon" in parts:
        t += [("tendon-1dof", _tendon_task, ("1dof",)), ("tendon-2dof", _tendon_task, ("2dof",))]
    if "rod" in parts:
        t += [("rod-300", _rod_task, (300,)), ("rod-200", _rod_task, (200,))]
    return t


class _Pool:
    """Run ``(name, fn, args)`` tasks in at most ``jobs`` processes; stop those past ``deadline``."""

    def __init__(self, tasks, work, jobs, deadline):
        import multiprocessing as mp

        self.ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
        self.todo = list(tasks)
        self.work, self.jobs, self.deadline = work, max(1, jobs), deadline
        self.running, self.results = {}, {}
        self._fill()

    def _fill(self):
        while self.todo and len(self.running) < self.jobs:
            name, fn, args = self.todo.pop(0)
            q = self.ctx.Queue()
            p = self.ctx.Process(target=_child, args=(q, fn, self.work, args), daemon=True)
            p.start()
            self.running[name] = (p, q, time.perf_counter())

    def wait(self, log):
        import queue

        while self.running or self.todo:
            for name, (p, q, t) in list(self.running.items()):
                try:
                    r = q.get(timeout=0.2)
                except queue.Empty:
                    r = None
                    if not p.is_alive() and p.exitcode not in (None, 0):
                        r = {"ok": False, "seconds": time.perf_counter() - t, "reason": f"worker died (exit code {p.exitcode})"}
                    elif self.deadline is not None and time.perf_counter() > self.deadline:
                        p.terminate()
                        r = {"ok": False, "seconds": time.perf_counter() - t, "reason": "stopped: the run's time budget was used up"}
                if r is not None:
                    p.join(5)
                    del self.running[name]
                    self.results[name] = r
                    log(f"reproduce: {name}: {'done' if r['ok'] else 'left out: ' + r['reason']} ({r['seconds']:.1f} s)")
            if self.deadline is not None and time.perf_counter() > self.deadline:
                for name, _fn, _args in self.todo:
                    self.results[name] = {"ok": False, "seconds": 0.0, "reason": "not started: the run's time budget was used up"}
                self.todo = []
            self._fill()
        return self.results


def _child(q, fn, work, args):
    q.put(_timed(fn, work, *args))


# ----------------------------------------------------------------- sections


def _pub_note(*names) -> Text:
    return Text("Published values: " + "; ".join(source(n) for n in names) + ".", "p")


def mechanics_section(figs: dict) -> Section:
    from ..mechanics import Rod
    from ..report import axial_ambiguity_table, sensitivity_table, sine_rms_table
    from ..report._figures import fig_3_2, fig_3_3, fig_3_5_3_6

    sec = Section("Mechanics (section 3.1)", id="mechanics")
    sec.blocks.append(Text(
        "Two independent calculations side by side: the closed-form Euler-Bernoulli results the dissertation plots "
        "(eqs. 3.4 and 3.6) and crest's numerical Cosserat rod (shooting, fixed-step RK4). They must agree where linear "
        "theory holds; where they part, the difference is physics the linear theory leaves out (shear, large deflection)."))
    t = sine_rms_table()
    sub = Section("Fig. 3.2: sine-load RMS against frequency", [
        Text("Beam pinned at both ends (eq. 3.4 is exact for a simply supported Euler-Bernoulli beam), L = 1 m, EI = 1 N m^2, "
             "f = A sin(N pi s), A = 16 pi^4 N/m as in the figure. The model is solved at an amplitude that keeps the largest slope "
             "at 1e-4 rad (the figure's amplitude would bend a real rod far past linear theory) and scaled linearly to A. "
             "The remaining difference is the rod's shear compliance, EI omega^2 / (G A) by Timoshenko beam theory (last "
             f"column), which eq. 3.4 leaves out: the two columns agree to within "
             f"{100 * float(((t['rel_diff'] - t['timoshenko_shear']).abs() / t['timoshenko_shear']).max()):.2g} % of the shear term."),
        Table("fig_3_2", t, "RMS deflection: eq. 3.4 against the Cosserat model", {
            "N": (None, "N"), "omega_rad_per_m": (None, "omega (rad/m)"), "eq_3_4_rms_m": ("RMS deflection (m)", "eq. 3.4"),
            "model_rms_m": ("RMS deflection (m)", "Cosserat model"), "rel_diff": ("relative difference", "model / eq. 3.4 - 1"),
            "timoshenko_shear": ("relative difference", "Timoshenko shear term")}, digits={"rel_diff": 6, "timoshenko_shear": 6, "eq_3_4_rms_m": 6, "model_rms_m": 6}),
        Figure("fig_3_2.png", "Fig. 3.2 regenerated: RMS deflection falls as N^-4; markers are the Cosserat model."),
    ])
    figs["fig_3_2.png"] = lambda: fig_3_2(t)
    sec.blocks.append(sub)
    rod = Rod.circular(L=0.2, diameter=1.4e-3, E=207e9, G=79e9)
    tb, s, shapes = axial_ambiguity_table(rod)
    sec.blocks.append(Section("Fig. 3.3: axial ambiguity", [
        Text("200 mm, 1.4 mm spring-steel rod, a load at mu = 100 mm: 1 N normal to the rod, and loads with an axial part "
             "whose normal part is chosen so the tip deflection is the same. The dissertation shows the shapes are nearly "
             f"identical (no numbers printed); the table gives the size: a force {100 * (tb['magnitude_N'].iloc[-1] - 1):.0f} % "
             f"larger and {tb['angle_deg'].iloc[-1]:.0f} degrees off changes the shape by at most "
             f"{tb['max_shape_diff_m'].iloc[-1] * 1e6:.0f} micrometres, below any camera's resolution."),
        Table("fig_3_3", tb, "Loads that bend the rod alike", {
            "Fa_N": (None, "axial part (N)"), "Fn_N": (None, "normal part (N)"), "magnitude_N": (None, "|F| (N)"),
            "angle_deg": (None, "angle from normal (deg)"), "max_shape_diff_m": (None, "max shape difference (m)")}, digits={"Fn_N": 4, "magnitude_N": 4, "angle_deg": 1, "max_shape_diff_m": 7}),
        Figure("fig_3_3.png", "Fig. 3.3 regenerated: the centrelines overlap; right, the largest distance between them."),
    ]))
    figs["fig_3_3.png"] = lambda: fig_3_3(tb, s, shapes, 100.0)
    st = sensitivity_table()
    sec.blocks.append(Section("Figs. 3.5 and 3.6: sensitivities of a tip-deflection measurement", [
        Text("L = 1 m, EI = 1 N m^2, one normal point load F at mu; dF/d delta and d mu/d delta from eq. 3.6 (linear theory) and "
             f"from central differences of the Cosserat model's tip deflection. At F = {st['F_N'].min():g} N they agree to "
             f"{float(np.abs(st[st['F_N'] == st['F_N'].min()][['ratio_dF', 'ratio_dmu']] - 1).max().max()):.1e} (relative); "
             "as the load grows the model's sensitivities rise above linear theory, most near the tip (Fig. 3.6): "
             "a stiffening rod makes both estimates less certain."),
        Table("fig_3_5_3_6", st, "eq. 3.6 against the Cosserat model", {
            "F_N": (None, "F (N)"), "mu_m": (None, "mu (m)"),
            "eq_3_6_dF_ddelta_N_per_m": ("dF/d delta (N/m)", "eq. 3.6"), "model_dF_ddelta_N_per_m": ("dF/d delta (N/m)", "Cosserat"),
            "eq_3_6_dmu_ddelta": ("d mu/d delta", "eq. 3.6"), "model_dmu_ddelta": ("d mu/d delta", "Cosserat"),
            "ratio_dF": ("model / eq. 3.6", "dF"), "ratio_dmu": ("model / eq. 3.6", "d mu")}, digits={"ratio_dF": 4, "ratio_dmu": 4}),
        Figure("fig_3_5.png", "Fig. 3.5 regenerated: eq. 3.6 for four load magnitudes."),
        Figure("fig_3_6.png", "Fig. 3.6 regenerated: Cosserat model (circles) against eq. 3.6 (lines)."),
    ]))
    figs["fig_3_5.png"] = lambda: fig_3_5_3_6(st, False)
    figs["fig_3_6.png"] = lambda: fig_3_5_3_6(st, True)
    return sec


def _merge_methods(dataset: Path, methods) -> ReportInputs:
    """One ReportInputs over several single-method output folders of a dataset."""
    parts = [read_inputs(dataset, dataset / f"out-{m}") for m in methods]
    base = parts[0]
    for name in ("estimates", "fits", "distribution", "failures"):
        frames = []
        for m, p in zip(methods, parts):
            f = getattr(p, name)
            if f is None:
                continue
            if name in ("fits", "distribution"):
                f = with_method(f, p.estimates)
            if name == "failures":
                f = f.assign(stage=[s if s != "estimate" else f"estimate --method {m}" for s in f["stage"].astype(str)])
            frames.append(f)
        setattr(base, name, pd.concat(frames, ignore_index=True).drop_duplicates() if frames else None)
    return base


_ROD_LABELS = {"rod_mm": (None, "rod (mm)"), "test": (None, "test"), "case": (None, "case"), "truth_matches_published": (None, "bench truth = published"),
               **{f"converged_{m}": ("converged", method_name(m)) for m in ("fourier", "dirac", "gaussian")}}


def _compare_labels(df):
    labels, pm, digits = dict(_ROD_LABELS), {}, {}
    for c in df.columns:
        if c in labels:
            continue
        std = c.replace("_crest_", "_crest_std_")
        if std != c and std in df.columns:
            pm[c] = std
    for c in df.columns:
        if c in labels or c in pm.values():
            continue
        parts = c.split("_")
        d = parts[0] == "d"
        if d:
            parts = parts[1:]
        head = parts[0]
        who = {"true": "truth", "published": "published", "crest": "crest"}
        name = next((who[p] for p in parts if p in who), "")
        meth = next((method_name(p) for p in parts if p in ("fourier", "dirac", "gaussian")), "")
        lab = "crest - published" if d else name
        if head == "rms":
            grp = f"RMS shape error (mm){': ' + meth if meth else ''}"
        elif head.startswith("s") and head[1:].isdigit() or head == "s":
            grp = f"location{' ' + head[1:] if head[1:] else ''} (mm){': ' + meth if meth and name != 'truth' else ''}"
        elif head == "magnitude":
            grp = f"magnitude (N){': ' + meth if meth and name != 'truth' else ''}"
        elif head in ("plane", "actuation", "load"):
            labels[c] = (None, c.replace("_", " ").replace(" cm", " (cm)"))
            if c.endswith("_cm"):
                digits[c] = 1
            continue
        else:
            grp = None
        labels[c] = (grp, lab)
        if c.endswith("_mm") and head != "rms":
            digits[c] = 1
    return labels, pm, digits


def rod_frames(datasets) -> tuple:
    """``(estimates, truth, cases, failures, {L: ReportInputs})`` of rod bench datasets {L: path}, methods merged."""
    inps = {L: _merge_methods(Path(d), ROD_METHODS) for L, d in datasets.items()}

    def cat(name):
        frames = [getattr(i, name) for i in inps.values() if getattr(i, name) is not None]
        return pd.concat(frames, ignore_index=True) if frames else None

    return cat("estimates"), cat("truth"), cat("cases"), cat("failures"), inps


def rod_section(results: dict, figs: dict) -> tuple[Section, dict]:
    sec = Section("Tables 3.2 and 3.3: rod bench", id="rod")
    sec.blocks.append(Text(SYNTHETIC_NOTE, "note"))
    datasets = {}
    for L in (200, 300):
        r = results.get(f"rod-{L}")
        if r and r["ok"]:
            datasets[L] = r["dataset"]
        elif r:
            sec.blocks.append(Text(f"rod-{L} bench left out: {r['reason']}", "warn"))
    if not datasets:
        return sec, {}
    est, truth, cases, fails, inps = rod_frames(datasets)
    sec.blocks.append(Text(
        "Each rod: 1920 x 1080 camera images rendered by crest simulate (default noise), segmented by crest segment and "
        "estimated twice by crest estimate (--method fourier, 21 terms; --method dirac), K from cases.csv. Table 3.3's "
        "individual peg forces were not published (only the base force), so the bench chooses them (see "
        "crest.benches.rod); its magnitudes are of the base force, as in the dissertation. Locations are the arc "
        "length of each load (Fourier: of a peak; the contract's load rows), magnitudes the resultant at the base "
        "(Fourier: the integral of the distribution over the rod, as in section 3.2.2)."))
    comps = {}
    for table, name in (("3.2", "table_3_2"), ("3.3", "table_3_3")):
        c = rod_comparison(table, est, truth, cases)
        comps[table] = c
        if c.empty:
            continue
        labels, pm, digits = _compare_labels(c)
        sec.blocks.append(Table(f"table_{table.replace('.', '_')}", c, f"Table {table} on the virtual bench beside the published values (± one standard deviation)", labels, pm, digits, links={"case": "rod-"}))
    sec.blocks.append(_pub_note("table_3_2", "table_3_3"))
    if fails is not None and len(fails):
        sec.blocks.append(Table("rod_failures", fails[["case", "stage", "reason"]].astype(str).drop_duplicates().reset_index(drop=True), "Cases a stage flagged (the other cases are reported)"))
    fig37 = [("single-18", "(a) Table 3.2 test 18"), ("single-14", "(b) test 14"), ("single-12", "(c) test 12"),
             ("double-04", "(d) Table 3.3 test 4"), ("double-05", "(e) test 5"), ("double-06", "(f) test 6")]
    have = {c for i in inps.values() for c in i.estimates["case"].astype(str)}
    if any(c in have for c, _ in fig37):
        sec.blocks.append(Section("Fig. 3.7 regenerated", [Text(
            "The dissertation's Fig. 3.7 shows tests 18, 14 and 12 of Table 3.2 and tests 4, 5 and 6 of Table 3.3; here are "
            "the same load cases on the bench (every case follows below).")] + [Figure(f"rod-{c}.png", f"{lab}: {c}") for c, lab in fig37 if c in have]))
    cases_sec = Section("Cases (Fig. 3.7 style)", [Text(
        "Every bench case: the extracted points over the rendered image, each method's fitted model, estimated loads "
        "(red arrows: Dirac; blue lines: the Fourier distribution, scaled for visibility) and the true load locations (X).")])
    for L, inp in inps.items():
        for case in dict.fromkeys(inp.estimates["case"].astype(str)):
            fname = f"rod-{case}.png"
            figs[fname] = case_figure_maker(inp, case)
            cases_sec.blocks.append(Figure(fname, f"{L} mm rod, {case}", id=f"rod-{case}"))
    sec.blocks.append(cases_sec)
    return sec, comps


def tendon_section(results: dict, figs: dict) -> tuple[Section, dict]:
    sec = Section("Tables 4.2-4.4: tendon-robot bench", id="tendon")
    sec.blocks.append(Text(SYNTHETIC_NOTE, "note"))
    sec.blocks.append(Text(
        "Tracker and tension files made by crest simulate from crest.benches.tendon (the tables' load-cell "
        "readings and true locations; the stroke-to-tension law is the bench's own, documented there, since the "
        "dissertation gives actuation as a stroke only), then crest calibrate (linear density from the gravity-only "
        "poses) and crest estimate (Gaussian loads, K from cases.csv). Published locations are converted from cm to mm."))
    comps, cal_rows = {}, []
    for robot, tables in (("1dof", ("4.2", "4.3")), ("2dof", ("4.4",))):
        r = results.get(f"tendon-{robot}")
        if not r:
            continue
        if not r["ok"]:
            sec.blocks.append(Text(f"{robot} bench left out: {r['reason']}", "warn"))
            continue
        ds = Path(r["dataset"])
        inp = read_inputs(ds)
        for table in tables:
            c = tendon_comparison(table, inp.estimates, inp.truth, inp.cases)
            comps[table] = c
            if c.empty:
                continue
            labels, pm, digits = _compare_labels(c)
            sec.blocks.append(Table(f"table_{table.replace('.', '_')}", c, f"Table {table} on the virtual bench beside the published values (± one standard deviation)", labels, pm, digits, links={"case": f"tendon-{robot}-"}))
        if inp.calibration is not None and len(inp.calibration):
            dens = published("tendon_density").set_index("robot").loc[robot]
            pub = (float(dens["linear_density"]), f"section {dens['section']}")
            for rec in inp.calibration.to_dict("records"):
                p = pub if rec["parameter"] == "linear_density" else (np.nan, "")  # the dissertation calibrates rho only
                cal_rows.append({"robot": robot, "parameter": rec["parameter"], "crest": rec["value"], "crest_std": rec["std"], "unit": rec["unit"],
                                 "published": p[0], "d_crest_minus_published": rec["value"] - p[0], "source": p[1]})
        if inp.failures is not None and len(inp.failures):
            sec.blocks.append(Table(f"tendon_{robot}_failures", inp.failures[["case", "stage", "reason"]].astype(str).reset_index(drop=True), f"{robot}: cases a stage flagged"))
        sub = Section(f"{robot} cases (3D)", [])
        for case in dict.fromkeys(inp.estimates["case"].astype(str)):
            fname = f"tendon-{robot}-{case}.png"
            figs[fname] = case_figure_maker(inp, case)
            sub.blocks.append(Figure(fname, f"{robot} robot, {case}: {figure_contents(inp, case)}", id=f"tendon-{robot}-{case}"))
        sec.blocks.append(sub)
    if cal_rows:
        sec.blocks.insert(2, Table("calibration", pd.DataFrame(cal_rows), "crest calibrate on the bench's gravity-only poses beside the dissertation's calibrated density (the bench simulates with the published value)", {"d_crest_minus_published": (None, "crest - published")}, pm={"crest": "crest_std"}, digits={"crest": 4, "published": 3, "d_crest_minus_published": 4}))
    sec.blocks.append(_pub_note("table_4_2", "table_4_3", "table_4_4"))
    return sec, comps


def stiffness_section(results: dict, figs: dict) -> Section:
    sec = Section("Fig. 2.6: stiffness controller", id="stiffness")
    r = results.get("stiffness")
    if not r["ok"]:
        sec.blocks.append(Text(f"left out: {r['reason']}", "warn"))
        return sec
    d = Path(r["dataset"])
    fit = pd.read_parquet(d / "stiffness_fit.parquet")
    pub = published("fig_2_6")
    max_err = float(pub[pub["quantity"] == "max_displacement_error"]["value"].iloc[0])
    sec.blocks.append(Text(
        "The experiment of section 2.3 in closed-loop simulation (crest stiffness): the PCR of section 2.3 held at its "
        "reference pose by the integral stiffness law (beta = 1) while 0-0.6 kg are added, axial (two poses) and "
        "transverse (three poses), for K_d = 500, 200 and 166.7 N/m, with the dissertation's sensor noise. The "
        "dissertation prints no slopes, only that the largest deviation from the desired line was 5 mm; the "
        "simulation shows what the control law achieves when the model is right, not the modelling error the "
        "dissertation discusses for the real robot."))
    keep = [c for c in ("kd", "series", "expected_N_per_m", "stiffness_N_per_m", "std_N_per_m", "error_percent", "max_deviation_mm", "n_points") if c in fit.columns]
    sec.blocks.append(Table("fig_2_6", fit[keep], "Fitted stiffness per series (displacement = F / k + b) beside the desired one", {
        "kd": (None, "K_d (N/m)"), "series": (None, "series"), "expected_N_per_m": ("stiffness (N/m)", "desired"),
        "stiffness_N_per_m": ("stiffness (N/m)", "crest (closed loop)"), "error_percent": (None, "error (%)"),
        "max_deviation_mm": (None, "max deviation (mm)"), "n_points": (None, "weights")}, pm={"stiffness_N_per_m": "std_N_per_m"}, digits={"stiffness_N_per_m": 1, "expected_N_per_m": 1, "error_percent": 2, "max_deviation_mm": 2}))
    worst = float(fit["max_deviation_mm"].max()) if "max_deviation_mm" in fit else np.nan
    sec.blocks.append(Table("fig_2_6_summary", pd.DataFrame([{"quantity": "largest deviation from the desired line (mm)", "published": max_err, "crest": worst, "d_crest_minus_published": worst - max_err}]),
                            "The one number the dissertation quotes for Fig. 2.6", {"d_crest_minus_published": (None, "crest - published")}, digits={"published": 2, "crest": 2, "d_crest_minus_published": 2}))
    sec.blocks.append(_pub_note("fig_2_6"))
    if (d / "stiffness.png").exists():
        figs["fig_2_6.png"] = ("copy", d / "stiffness.png")
        sec.blocks.append(Figure("fig_2_6.png", "Fig. 2.6 regenerated: force against displacement, desired stiffness lines (crest stiffness)."))
    return sec


def reproduce(out="reports", *, only=PARTS, jobs: int = 2, work=None, budget: float | None = None, command=None, log=print) -> dict:
    """Build the reproduction report in ``out``; returns ``{part: seconds}``.

    ``budget``: seconds after which bench parts still running are stopped and left
    out (the page says so); None waits for all.
    """
    only = tuple(only)
    bad = [p for p in only if p not in PARTS]
    if bad:
        raise ValueError(f"unknown part {bad[0]!r} (choose from {', '.join(PARTS)})")
    t0 = time.perf_counter()
    own = work is None
    work = Path(tempfile.mkdtemp(prefix="crest-reproduce-")) if own else Path(work)
    work.mkdir(parents=True, exist_ok=True)
    try:
        tasks = _tasks(only)
        deadline = t0 + budget if budget else None
        runner = _Pool(tasks, work, jobs, deadline)
        figs, sections, timing = {}, [], []
        if "mechanics" in only:
            t = time.perf_counter()
            sections.append(mechanics_section(figs))
            timing.append(("mechanics", time.perf_counter() - t, "ok"))
        results = runner.wait(log)
        for name, _, _ in tasks:
            r = results[name]
            timing.append((name, r["seconds"], "ok" if r["ok"] else r["reason"]))
        comps = {}
        if "rod" in only:
            s, c = rod_section(results, figs)
            sections.append(s)
            comps.update(c)
        if "tendon" in only:
            s, c = tendon_section(results, figs)
            sections.append(s)
            comps.update(c)
        if "stiffness" in only:
            sections.append(stiffness_section(results, figs))
        page = Page(title="crest reproduce: the dissertation's results, regenerated")
        page.intro.append(Text(
            "Every result of V. Aloi, Model Based Force Estimation and Stiffness Control for Continuum Robots (2022) that "
            "crest can regenerate, beside the published numbers with the difference (crest minus published). Published "
            "numbers are transcribed in crest/report/published/*.csv with their source; nothing on this page is typed in "
            "by hand."))
        page.intro.append(Text(SYNTHETIC_NOTE, "note"))
        left = [p for p in PARTS if p not in only]
        if left:
            page.intro.append(Text("Not regenerated in this run: " + ", ".join(left) + ".", "warn"))
        if comps:
            m = mean_error_comparison(comps)
            if len(m):
                m["method"] = m["method"].map(method_name)
                page.intro.append(Table("mean_errors", m, "The mean errors the text quotes, recomputed from its tables, and crest's on the bench", {
                    "table": (None, "table"), "method": (None, "method"), "quantity": (None, "mean error"), "tests": (None, "tests"),
                    "quoted_in_text": ("published", "quoted"), "recomputed_from_table": ("published", "from its table"),
                    "crest_on_bench": ("crest (synthetic bench)", "all tests"), "d_crest_minus_quoted": ("crest (synthetic bench)", "crest - quoted"),
                    "crest_converged_only": ("crest (synthetic bench)", "converged only"), "not_converged": ("crest (synthetic bench)", "not converged")}))
        run_table = Table("run_time", pd.DataFrame(), f"Wall time per part ({jobs} worker process(es); bench parts run in parallel, then the figures)", digits={"seconds": 1})
        sections.append(Section("Run", [run_table], id="run"))
        page.sections = sections
        t_fig = time.perf_counter()

        def finish():
            timing.append(("figures", time.perf_counter() - t_fig, f"{len(figs)} PNG"))
            timing.append(("total (wall)", time.perf_counter() - t0, ""))
            run_table.df = pd.DataFrame(timing, columns=["part", "seconds", "status"])

        h = hashlib.sha256()
        for p in sorted(work.glob("*/crest.toml")):
            h.update(p.read_bytes())
        page.provenance = provenance(None, command)
        page.provenance["bench configs"] = f"sha256:{h.hexdigest()[:16]}"
        makers = {name: (lambda src=mk[1]: src) if isinstance(mk, tuple) else mk for name, mk in figs.items()}
        write_page(page, makers, Path(out), jobs=jobs, before_html=finish)
        return {name: s for name, s, _ in timing}
    finally:
        if own:
            shutil.rmtree(work, ignore_errors=True)

