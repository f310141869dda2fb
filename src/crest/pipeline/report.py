"""``crest report``: whatever intermediates exist in DIR -> DIR/report/index.html, PNGs, CSVs.

The report folder is built beside its target and renamed into place (never left
half written).  Nothing in the dataset folder outside DIR is touched.
"""

from __future__ import annotations

import hashlib
import shlex
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from .. import __version__
from ..kinds import get_kind
from ..report import Figure, Page, ReportInputs, dataset_page, iter_blocks, render_html, save_png, table_csvs
from ..schemas import TRUTH_COLUMNS, CrestInputError, check_case_ids, load_config, read_csv
from .._files import atomic_write_text, staged_directory
from ..engine import output_dir


@dataclass
class ReportResult:
    index: Path
    n_cases: int
    n_failures: int


def provenance(config_path=None, command=None) -> dict:
    """The footer: crest version, config hash (SHA-256 of crest.toml, first 16 hex), command line."""
    out = {"crest": __version__}
    if config_path is not None:
        out["config"] = f"{Path(config_path).name} sha256:{hashlib.sha256(Path(config_path).read_bytes()).hexdigest()[:16]}"
    out["command"] = command if command is not None else shlex.join(["crest", *sys.argv[1:]])
    rev = _source_revision()
    if rev:
        out["source"] = rev
    return out


def _source_revision() -> str | None:
    """``src/crest tree <id>``: the git tree id of the installed package's files
    (:func:`crest._source.source_tree_id`), computed without running git; it equals
    ``git rev-parse <commit>:src/crest`` for the commit the package was installed from."""
    from .._source import source_tree_id

    tree = source_tree_id()
    return f"src/crest tree {tree[:12]}" if tree else None


def _parquet(path: Path):
    if not path.exists():
        return None
    try:
        df = pd.read_parquet(path)
    except Exception as e:  # corrupt or foreign file: one line, not a traceback
        raise CrestInputError(path, f"cannot read Parquet: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}") from None
    return check_case_ids(df, path)  # its ids name the report's files: checked like input ids


def read_inputs(dataset, out=None) -> ReportInputs:
    """Load everything a report can show from DATASET and DIR (missing pieces stay None)."""
    dataset = Path(dataset)
    cfg = load_config(dataset / "crest.toml")
    d = output_dir(dataset, out)
    est = _parquet(d / "estimates.parquet")
    failures = _parquet(d / "failures.parquet")
    if est is None and (failures is None or not (failures["stage"] == "estimate").any()):
        setup = get_kind(cfg.kind).shapes or "segment"
        first = "" if (d / "shapes.parquet").exists() else f"`crest {setup} {dataset}` then "
        raise CrestInputError(d / "estimates.parquet", f"no estimates yet: run {first}`crest estimate {dataset}` (or `crest run {dataset}`)")
    cases = read_csv(dataset / "cases.csv", {"case": "str"}, what="cases file") if (dataset / "cases.csv").exists() else None
    truth = read_csv(dataset / "truth.csv", {"case": "str", "load": "int", "s_mm": "float?", "magnitude_N": "float?"}, what="truth file") if (dataset / "truth.csv").exists() else None
    if truth is not None:
        truth = truth[list(TRUTH_COLUMNS)]
    inp = ReportInputs(
        kind=cfg.kind, name=cfg.name, length_mm=cfg.rod.length * 1e3, estimates=est,
        shapes=_parquet(d / "shapes.parquet"), fits=_parquet(d / "fits.parquet"),
        distribution=_parquet(d / "distribution.parquet"), calibration=_parquet(d / "calibration.parquet"),
        failures=failures, truth=truth, cases=cases, true_shapes=_parquet(dataset / "true_shapes.parquet"),
    )
    kind = get_kind(cfg.kind)
    if kind.report_inputs is not None:  # what the kind's figures draw besides DIR's tables
        kind.report_inputs(inp, dataset, cfg, d)
    inp.provenance = provenance(dataset / "crest.toml")
    return inp


_RENDER: list = []  # (name, maker, stage) for forked figure workers


def _render(i: int):
    name, make, stage = _RENDER[i]
    fig = make()
    if isinstance(fig, (str, Path)):  # an existing PNG (another stage's figure): copied as is
        from PIL import Image

        shutil.copyfile(fig, stage / name)
        with Image.open(stage / name) as im:
            return im.size
    return save_png(fig, stage / name)


def write_page(page: Page, figures: dict, report_dir, *, jobs: int = 1, before_html=None) -> Path:
    """Render figures and page into ``report_dir`` (built beside it, replaced on success).

    ``figures``: ``{png name: callable -> matplotlib figure | path of a PNG to copy}``,
    rendered by ``jobs`` forked processes when more than one (the makers are closures:
    fork shares them without pickling).  ``before_html()`` runs after the figures.
    """
    import multiprocessing as mp

    report_dir = Path(report_dir)
    with staged_directory(report_dir, overwrite=True) as stage:
        _RENDER[:] = [(name, make, stage) for name, make in figures.items()]
        try:
            if jobs > 1 and len(_RENDER) > 1 and "fork" in mp.get_all_start_methods():
                with mp.get_context("fork").Pool(jobs) as pool:
                    got = pool.map(_render, range(len(_RENDER)), chunksize=1)
            else:
                got = [_render(i) for i in range(len(_RENDER))]
        finally:
            names = [n for n, _, _ in _RENDER]
            _RENDER.clear()
        sizes = dict(zip(names, got))
        if before_html is not None:
            before_html()
        for b in iter_blocks(page):
            if isinstance(b, Figure) and b.file in sizes:
                b.width, b.height = sizes[b.file]
        for name, text in table_csvs(page).items():
            atomic_write_text(stage / name, text)
        atomic_write_text(stage / "index.html", render_html(page))
    return report_dir / "index.html"


def report(dataset, out=None, *, command=None, jobs: int = 1, log=print) -> ReportResult:
    """Write DIR/report/; returns where and how many cases / failures it shows.

    ``jobs``: processes rendering the figures (forked; 1 renders in this process).
    """
    inp = read_inputs(dataset, out)
    if command is not None:
        inp.provenance["command"] = command
    page, figures = dataset_page(inp)
    index = write_page(page, figures, output_dir(dataset, out) / "report", jobs=jobs or 1)
    n = 0 if inp.estimates is None else inp.estimates["case"].nunique()
    nf = 0 if inp.failures is None else len(inp.failures)
    return ReportResult(index=index, n_cases=int(n), n_failures=int(nf))
