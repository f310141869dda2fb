"""Every module of crest compiles without warnings (an invalid escape such as ``"\\["`` in a
docstring is a DeprecationWarning on 3.11 and a SyntaxWarning from 3.12; it once slipped into a
CLI docstring and only showed in CI's warnings summary)."""

import warnings
from pathlib import Path

import crest

SRC = Path(crest.__file__).resolve().parent


def test_every_module_compiles_without_warnings():
    files = sorted(SRC.rglob("*.py"))
    assert len(files) > 50  # the package, not an empty folder
    noisy = []
    for f in files:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            compile(f.read_text(encoding="utf-8"), str(f), "exec")
        noisy += [f"{f.relative_to(SRC)}:{w.lineno}: {w.message}" for w in caught]
    assert not noisy, "\n".join(noisy)
