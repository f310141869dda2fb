"""Reports: result tables in the dissertation's layout, figures, a self-contained HTML page.

>>> from crest.report import rod_tables, published
>>> published("table_3_2").shape
(18, 10)
"""

from ._dataset import METHOD_NAMES, ReportInputs, dataset_page, method_name
from ._figures import rod_case_figure, save_png, tracker_case_figure
from ._html import Figure, Page, Section, Table, Text, iter_blocks, iter_tables, render_html, table_csvs
from ._published import TABLES as PUBLISHED_TABLES
from ._published import published, quoted_mean, source
from ._tables import error_summary, load_pairs, methods_of, rod_tables, tendon_table
from ._validation import axial_ambiguity_table, sensitivity_table, simply_supported_sine, sine_rms_table, tip_sensitivities, unit_rod

__all__ = [
    "METHOD_NAMES",
    "PUBLISHED_TABLES",
    "Figure",
    "Page",
    "ReportInputs",
    "Section",
    "Table",
    "Text",
    "axial_ambiguity_table",
    "dataset_page",
    "error_summary",
    "iter_blocks",
    "iter_tables",
    "load_pairs",
    "method_name",
    "methods_of",
    "published",
    "quoted_mean",
    "render_html",
    "rod_case_figure",
    "rod_tables",
    "save_png",
    "sensitivity_table",
    "simply_supported_sine",
    "sine_rms_table",
    "source",
    "table_csvs",
    "tendon_table",
    "tip_sensitivities",
    "tracker_case_figure",
    "unit_rod",
]
