"""Virtual benches and ``crest reproduce``: beside the pipeline, never inside it.

A bench writes a dataset (``crest.toml`` and load tables from the dissertation's
tables) and drives the pipeline stages on it; the stages never import a bench.

* :mod:`crest.benches.rod` -- the 24 rod cases of Tables 3.2 and 3.3;
* :mod:`crest.benches.tendon` -- the tendon robots of Tables 4.2-4.4;
* :mod:`crest.benches.camera` -- the rod bench through tilted, distorted, calibrated cameras;
* :mod:`crest.benches.reproduce` -- every bench through the pipeline, set beside the published
  numbers (:func:`crest.benches.reproduce.reproduce`).  Not imported here: it loads the report
  and the stages (~3 s), which a bench's inputs do not need.

>>> from crest.benches import bench_loads
>>> len(bench_loads(200))  # load rows of the 200 mm rod
15
"""

from .camera import run_bench
from .rod import bench_loads, double_magnitudes, rod_for, write_bench
from .tendon import bench_inputs, config_text, hide_density, paired_plane_inputs, published_density, simulate_bench, write_bench_inputs

__all__ = [
    "bench_inputs",
    "bench_loads",
    "config_text",
    "double_magnitudes",
    "hide_density",
    "paired_plane_inputs",
    "published_density",
    "rod_for",
    "run_bench",
    "simulate_bench",
    "write_bench",
    "write_bench_inputs",
]
