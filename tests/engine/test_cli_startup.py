"""``crest --help`` must not pay for the scientific stack: the CLI imports pandas, numba and
the mechanics only inside the commands that need them."""

import subprocess
import sys

HEAVY = ("pandas", "numba", "scipy", "matplotlib", "cv2", "crest.mechanics", "crest.estimation")


def test_cli_import_is_light():
    code = "import sys, crest.cli; print(' '.join(m for m in %r if m in sys.modules))" % (HEAVY,)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"importing crest.cli loaded: {out}"


def test_lazy_schema_names_resolve():
    import crest.schemas as s

    assert callable(s.read_csv) and "case" in s.TRUTH_COLUMNS and callable(s.pixel_from_base)
    assert set(s.__all__) <= set(dir(s))
