"""CLI conventions: every command's usage errors exit 2 in click's one format; ``crest run`` takes
every stage's options; module paths only with ``-v``; the run ends with the report's path; the
pipeline's lines also go to the stdlib logger ``crest``."""

from __future__ import annotations

import functools
import importlib
import logging
import subprocess
import sys

import pytest
import typer
from typer.testing import CliRunner

from _support.sample import copy_sample
from crest.cli import app
from crest.cli._options import MethodChoice, SolverChoice

runner = CliRunner()
COMMANDS = {name: cmd for name, cmd in typer.main.get_command(app).commands.items()}
ENGINE_OPTIONS = {"out", "force", "jobs", "scheduler", "quiet", "verbose", "help"}

DS = "no-such-dataset"  # never read: parsing fails first
SIM = ["loads.csv", "--config", "crest.toml", "--out", "ds"]
#: command -> (arguments, the option whose value is refused | "missing --x" | None: an extra argument);
#: each a bad value, a bad choice, a contradiction or a missing part
BAD = {
    "segment": [
        ([DS, "--spacing-mm", "inf"], "--spacing-mm"),
        ([DS, "--spacing-mm", "nan"], "--spacing-mm"),
        ([DS, "--spacing-mm", "-1"], "--spacing-mm"),
        ([DS, "--jobs", "-1"], "--jobs"),
        ([DS, "--quiet", "--verbose"], "--quiet"),
    ],
    "ingest": [([DS, "extra"], None)],  # its only option is --out: any path
    "calibrate": [([DS, "extra"], None)],
    "estimate": [
        ([DS, "--method", "foo"], "--method"),
        ([DS, "--solver", "newton"], "--solver"),
        ([DS, "--n-loads", "three"], "--n-loads"),
        ([DS, "--n-loads", "-1"], "--n-loads"),
        ([DS, "--fourier-terms", "0"], "--fourier-terms"),
        ([DS, "--jobs", "2", "--scheduler", "tcp://localhost:8786"], "--jobs"),
    ],
    "report": [([DS, "--jobs", "0"], "--jobs")],
    "run": [
        ([DS, "--method", "foo"], "--method"),
        ([DS, "--solver", "newton"], "--solver"),
        ([DS, "--n-loads", "three"], "--n-loads"),
        ([DS, "--spacing-mm", "inf"], "--spacing-mm"),
        ([DS, "--fourier-terms", "x"], "--fourier-terms"),
        ([DS, "--quiet", "--verbose"], "--quiet"),
    ],
    "simulate": [
        ([*SIM, "--noise", "nan"], "--noise"),
        ([*SIM, "--blur-px", "-1"], "--blur-px"),
        ([*SIM, "--light-gradient", "inf"], "--light-gradient"),
        ([*SIM, "--jpeg-quality", "101"], "--jpeg-quality"),
        ([*SIM, "--seed", "-1"], "--seed"),
        ([*SIM, "--tracker-noise-mm", "nan"], "--tracker-noise-mm"),
        (["loads.csv", "--out", "ds"], "missing --config"),
    ],
    "stiffness": [
        (["--out", "o", "--beta", "nan"], "--beta"),
        (["--out", "o", "--alpha", "inf"], "--alpha"),
        (["--out", "o", "--kd", "abc"], "--kd"),
        (["--out", "o", "--settle", "0"], "--settle"),
        (["--out", "o", "--true-e-gpa", "-1"], "--true-e-gpa"),
        (["--out", "o", "--use-calibration", "--model-e-gpa", "200"], "--model-e-gpa"),
        ([], "--out"),
    ],
    "reproduce": [
        (["--only", "rods"], "--only"),
        (["--only", ","], "--only"),
        (["--budget", "inf"], "--budget"),
        (["--jobs", "0"], "--jobs"),
    ],
}
CASES = [(cmd, args, opt) for cmd, rows in BAD.items() for args, opt in rows]


def _usage_error(cmd: str, r) -> str:
    """Assert click's usage-error format (exit 2, usage line, help hint, one Error box); the error text."""
    assert r.exit_code == 2, (r.exit_code, r.output)
    err = r.stderr
    assert err.startswith(f"Usage: crest {cmd} "), err
    assert f"Try 'crest {cmd} -h' for help." in err and "Error" in err, err
    assert "Traceback" not in r.output and "crest: " not in err, err
    assert r.stdout == "", r.stdout
    return " ".join(line.strip("│ ") for line in err.splitlines())


def test_the_table_walks_every_command():
    assert set(BAD) == set(COMMANDS) == {"segment", "ingest", "calibrate", "estimate", "report", "run", "simulate", "stiffness", "reproduce"}


@pytest.mark.parametrize("cmd", sorted(COMMANDS))
def test_help_exits_0(cmd):
    r = runner.invoke(app, [cmd, "--help"])
    assert r.exit_code == 0, r.output
    assert f"crest {cmd}" in r.stdout and "Example" in r.stdout


@pytest.mark.parametrize("cmd", sorted(COMMANDS))
def test_unknown_option_exits_2(cmd):
    args = SIM if cmd == "simulate" else [] if cmd in ("stiffness", "reproduce") else [DS]
    text = _usage_error(cmd, runner.invoke(app, [cmd, *args, "--no-such-option"]))
    assert "No such option: --no-such-option" in text


@pytest.mark.parametrize("cmd,args,opt", CASES, ids=[f"{c}-{'_'.join(a[-2:]) or 'none'}" for c, a, _ in CASES])
def test_bad_value_exits_2_naming_the_option(cmd, args, opt, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may be written, but if it were, not in the checkout
    text = _usage_error(cmd, runner.invoke(app, [cmd, *args]))
    if opt is None:
        assert "Got unexpected extra argument" in text, text
    elif opt.startswith("missing "):
        assert f"Missing option '{opt.split()[1]}'" in text, text
    else:
        assert f"Invalid value for '{opt}'" in text, text
    assert list(tmp_path.iterdir()) == []


def test_choices_match_the_estimators():
    from crest.estimation import METHODS, SOLVERS

    assert [m.value for m in MethodChoice] == list(METHODS)
    assert [s.value for s in SolverChoice] == list(SOLVERS)


def _options(cmd: str) -> dict:
    """``{param name: option strings}`` of a command's options."""
    return {p.name: tuple(p.opts + p.secondary_opts) for p in COMMANDS[cmd].params if p.opts[0].startswith("-")}


def test_run_takes_every_stage_option():
    from crest.pipeline.run import STAGES

    run_opts = _options("run")
    for st in STAGES:
        own = {k: v for k, v in _options(st.name).items() if k not in ENGINE_OPTIONS}
        for name, spelled in own.items():
            assert run_opts.get(name) == spelled, f"crest run lacks {st.name}'s {spelled}"
            assert name in st.options, f"{st.name}: {name} is not in Stage.options (the stage's memo key)"


@pytest.fixture
def recording_stages(monkeypatch):
    """The rod stages replaced by fakes with their signatures that record what they were given."""
    seen = {}
    for name in ("segment", "estimate", "report"):
        mod = importlib.import_module(f"crest.pipeline.{name}")

        @functools.wraps(getattr(mod, name))  # same signature: call_stage passes what the real one takes
        def fake(dataset, out=None, _name=name, **kw):
            seen[_name] = kw
            return []

        monkeypatch.setattr(mod, name, fake)
    return seen


def test_run_forwards_the_stage_options(tmp_path, recording_stages):
    ds = copy_sample("rod-200", tmp_path / "ds")
    args = ["run", str(ds), "--solver", "ekf", "--method", "gaussian", "-k", "2", "--fourier-terms", "5", "--spacing-mm", "2", "--no-overlays", "-j", "2", "-v"]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    est, seg, rep = (recording_stages[s] for s in ("estimate", "segment", "report"))
    assert {k: est[k] for k in ("solver", "method", "n_loads", "fourier_terms", "jobs")} == {"solver": "ekf", "method": "gaussian", "n_loads": 2, "fourier_terms": 5, "jobs": 2}
    assert type(est["solver"]) is str and type(est["method"]) is str  # plain strings, not the CLI's Enum members
    assert seg["spacing_mm"] == 2.0 and seg["overlays"] is False
    assert rep["jobs"] == 2
    assert "run: estimate (crest.pipeline.estimate.estimate)" in r.stderr  # the module only with -v
    assert "report:" not in r.stdout  # the fake report wrote no page


def test_run_on_sample_data_ends_with_the_report_path(tmp_path, caplog):
    ds = copy_sample("rod-200", tmp_path / "ds")
    with caplog.at_level(logging.DEBUG, logger="crest"):
        r = runner.invoke(app, ["run", str(ds), "--solver", "ekf", "--no-overlays"])
    assert r.exit_code == 0, r.output
    index = ds / "crest-out" / "report" / "index.html"
    assert r.stdout.splitlines()[-1] == f"report: {index}" and index.is_file()
    assert "crest.pipeline" not in r.output  # no module paths without -v
    assert r.stderr.splitlines().count("run: estimate") == 1
    # the same lines reach the stdlib logger, per stage
    by = {rec.name for rec in caplog.records}
    assert {"crest.run", "crest.segment", "crest.estimate"} <= by
    assert any(rec.name == "crest.estimate" and "single-01" in rec.getMessage() for rec in caplog.records)


def test_logging_is_silent_by_default_and_never_doubles_a_line():
    """No handler configured (as on the CLI): a failure line is printed once, not again by logging's last resort."""
    code = (
        "from crest.engine._progress import QUIET, Reporter as _Reporter\n"
        "r = _Reporter('segment', 0, QUIET)\n"
        "r.line('segment: c1: bad image', QUIET)\n"
        "r.line('segment: a detail', 2)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert p.stderr.splitlines() == ["segment: c1: bad image"] and p.stdout == ""


def test_api_messages_go_to_logging(tmp_path, caplog, recording_stages):
    import crest.api

    ds = copy_sample("rod-200", tmp_path / "ds")
    with caplog.at_level(logging.INFO, logger="crest"):
        crest.api.run(ds)  # quiet: nothing printed, but logged
    assert [rec.getMessage() for rec in caplog.records if rec.name == "crest.run"][:3] == ["run: segment", "run: estimate", "run: report"]
