"""Acceptance: headless Chromium opens the reports from disk; every table and image loads, no console error.

The page itself has no script.  The test works on a copy of the report folder into
whose ``index.html`` it injects a checker: it records ``console.error`` calls and
uncaught errors, and on ``load`` writes a JSON status (images that failed to decode,
table count, errors, the document title) into the DOM, which ``--dump-dom`` returns.
Chromium's own stderr log (``--enable-logging=stderr``) is scanned for console
errors and failed resource loads as a second, independent witness.  A full-page
screenshot is saved beside the copy (and into ``$CREST_SCREENSHOT_DIR`` if set).
"""

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium is not installed (apt-get install chromium; .ci/run does it)")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run", "--hide-scrollbars", "--allow-file-access-from-files"]

CHECKER = """<script>
window.__errors = [];
window.addEventListener('error', function (e) { window.__errors.push('error: ' + (e.message || (e.target && (e.target.src || e.target.href)) || 'resource')); }, true);
var __ce = console.error; console.error = function () { window.__errors.push('console.error: ' + Array.from(arguments).join(' ')); __ce.apply(console, arguments); };
window.addEventListener('load', function () {
  var imgs = Array.from(document.images);
  var broken = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0 && i.naturalHeight > 0); }).map(function (i) { return i.getAttribute('src'); });
  var tables = Array.from(document.querySelectorAll('table'));
  var empty = tables.filter(function (t) { return t.querySelectorAll('tbody tr').length === 0; }).map(function (t) { return t.id; });
  var s = document.createElement('pre'); s.id = 'crest-status';
  s.textContent = JSON.stringify({images: imgs.length, broken: broken, tables: tables.length, empty: empty, errors: window.__errors, title: document.title,
                                  scripts: document.scripts.length});
  document.body.appendChild(s);
});
</script>"""


def _chromium(args, profile, timeout=90):
    return subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *args], capture_output=True, text=True, timeout=timeout)


def open_report(report_dir: Path, work: Path, name: str):
    """Copy the report, inject the checker, load it headless; returns (status dict, chromium stderr, screenshot path)."""
    copy = work / name
    shutil.copytree(report_dir, copy)
    index = copy / "index.html"
    html = index.read_text(encoding="utf-8")
    assert "<script" not in html.lower()  # the report itself is script-free
    index.write_text(html.replace("<head>", "<head>" + CHECKER, 1), encoding="utf-8")
    url = index.resolve().as_uri()
    r = _chromium(["--enable-logging=stderr", "--v=0", "--virtual-time-budget=10000", "--dump-dom", url], work / f"profile-{name}-1")
    m = re.search(r'<pre id="crest-status">(.*?)</pre>', r.stdout, re.S)
    assert m, f"no status marker in the DOM (chromium rc {r.returncode}): {r.stderr[-2000:]}"
    status = json.loads(m.group(1).replace("&quot;", '"').replace("&lt;", "<").replace("&gt;", ">").replace("&amp;", "&"))
    shot = work / f"{name}.png"
    _chromium([f"--screenshot={shot}", "--window-size=1280,4000", url.replace("index.html", "index.html")], work / f"profile-{name}-2")
    if os.environ.get("CREST_SCREENSHOT_DIR"):
        Path(os.environ["CREST_SCREENSHOT_DIR"]).mkdir(parents=True, exist_ok=True)
        shutil.copy(shot, Path(os.environ["CREST_SCREENSHOT_DIR"]) / shot.name)
    return status, r.stderr, shot


def _console_errors(stderr: str):
    """Console messages at error level, and failed loads, from Chromium's log."""
    bad = []
    for line in stderr.splitlines():
        if "CONSOLE" in line and re.search(r"ERROR|Uncaught|error", line):
            bad.append(line)
        elif "Failed to load resource" in line or "ERR_FILE_NOT_FOUND" in line:
            bad.append(line)
    return bad


def _check(status, stderr, shot, min_images, min_tables):
    assert status["errors"] == [], status["errors"]
    assert status["broken"] == [], f"broken images: {status['broken']}"
    assert status["images"] >= min_images and status["tables"] >= min_tables, status
    assert status["empty"] == [], f"tables without rows: {status['empty']}"
    assert status["scripts"] == 1  # only the injected checker: hostile text did not become a script
    assert "PWNED" not in status["title"]
    assert _console_errors(stderr) == []
    assert shot.exists() and shot.stat().st_size > 10_000


def test_dataset_report_loads_in_chromium(reported_dataset, tmp_path):
    ds, out = reported_dataset
    status, stderr, shot = open_report(out / "report", tmp_path, "dataset-report")
    # 3 cases -> 3 figures; single, multi, summary, failures tables
    _check(status, stderr, shot, min_images=3, min_tables=4)


def test_committed_reproduce_report_loads_in_chromium(tmp_path):
    reports = Path(__file__).resolve().parents[2] / "reports"
    if not (reports / "index.html").exists():
        pytest.skip("reports/ has not been generated in this checkout (run crest reproduce)")
    status, stderr, shot = open_report(reports, tmp_path, "reproduce-report")
    _check(status, stderr, shot, min_images=4, min_tables=4)
