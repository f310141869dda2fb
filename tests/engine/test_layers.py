"""The engine sits below the stages: importing it loads no stage, CLI, estimator or mechanics,
and crest._files / crest._blas load nothing of crest above the schemas."""

import subprocess
import sys

ABOVE_ENGINE = ("crest.pipeline", "crest.cli", "crest.estimation", "crest.mechanics", "crest.kinds", "crest.benches", "crest.report")


def _loaded(modules: str) -> set:
    code = f"import sys, {modules}; print(' '.join(m for m in sys.modules if m.startswith('crest')))"
    return set(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split())


def test_engine_imports_nothing_above_it():
    loaded = _loaded("crest.engine, crest.engine.executors.dask")
    assert "crest.engine._stage" in loaded
    assert not {m for m in loaded if m.startswith(ABOVE_ENGINE)}


def test_file_primitives_import_only_the_schemas():
    loaded = _loaded("crest._files, crest._blas")
    assert {"crest._files", "crest._blas"} <= loaded
    assert {m for m in loaded if m not in ("crest", "crest._files", "crest._blas") and not m.startswith("crest.schemas")} == set()
