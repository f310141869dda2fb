"""Virtual benches and ``crest reproduce``: beside the pipeline, never inside it.

A bench writes a dataset (``crest.toml`` and load tables from the dissertation's
tables) and drives the pipeline stages on it; the stages never import a bench.

* :mod:`crest.benches.rod` -- the 24 rod cases of Tables 3.2 and 3.3;
* :mod:`crest.benches.tendon` -- the tendon robots of Tables 4.2-4.4;
* :mod:`crest.benches.camera` -- the rod bench through tilted, distorted, calibrated cameras;
* :mod:`crest.benches.reproduce` -- every bench through the pipeline, set beside the published numbers
  (:func:`crest.benches.reproduce.reproduce`; the package attribute ``reproduce`` is that module).

The names below load on first use (PEP 562 module ``__getattr__``), so that
``crest reproduce --help`` does not pay for the report and the stages.

>>> from crest.benches import bench_loads
>>> len(bench_loads(200))  # load rows of the 200 mm rod
15
"""

from importlib import import_module

_LAZY = {
    "bench_loads": ".rod",
    "double_magnitudes": ".rod",
    "rod_for": ".rod",
    "write_bench": ".rod",
    "bench_inputs": ".tendon",
    "config_text": ".tendon",
    "hide_density": ".tendon",
    "paired_plane_inputs": ".tendon",
    "published_density": ".tendon",
    "simulate_bench": ".tendon",
    "write_bench_inputs": ".tendon",
    "run_bench": ".camera",
    "PARTS": ".reproduce",
}


def __getattr__(name):
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(__all__)


__all__ = sorted(_LAZY)
