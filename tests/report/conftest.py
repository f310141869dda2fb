from pathlib import Path

import pandas as pd
import pytest
from _support.sample import copy_sample

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data" / "rod-200"
HOSTILE = "<script>document.title='PWNED'</script><img src=x onerror=\"document.title='PWNED'\">"


@pytest.fixture(scope="session")
def reported_dataset(tmp_path_factory):
    """sample_data/rod-200 with hostile free text in cases.csv, estimated (Dirac) and reported.

    Returns ``(dataset, DIR)``; a segment failure of a ghost case is recorded so the
    failures table has a row.
    """
    from crest.engine import record_failures
    from crest.pipeline.run import run
    from crest.pipeline.report import report

    ds = tmp_path_factory.mktemp("report") / "rod-200"
    copy_sample(SAMPLE, ds)
    cases = pd.read_csv(ds / "cases.csv")
    cases["note"] = [HOSTILE, "peg & <b>bold</b>", "plain"][: len(cases)]
    cases.to_csv(ds / "cases.csv", index=False)
    out = ds / "crest-out"
    run(ds, out, upto="report", method="dirac", echo=lambda m: None)
    record_failures(out, "segment", [("ghost-01", "image unreadable: <img src=y onerror=alert(1)>")], inputs_digest="test")
    report(ds, out, command="crest report rod-200")
    return ds, out
