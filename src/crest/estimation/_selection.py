"""Choosing the number of loads K from the data (dissertation sec. 3.3: how many contacts?)."""

from __future__ import annotations

import numpy as np


def bic(rss: float, m: int, n: int) -> float:
    """Bayesian information criterion with the noise level profiled out: ``m ln(RSS/m) + n ln m``.

    ``rss``: the residual sum of squares (any consistent units), ``m`` independent residual
    components, ``n`` unknowns.
    """
    return float(m * np.log(max(rss, 1e-300) / m) + n * np.log(m))


def select_by_bic(fits, bic_of, admissible=None):
    """``(index, scores)``: the fit of ``fits`` with the lowest BIC among the admissible ones.

    ``bic_of(fit) -> float``; ``admissible(fit) -> bool`` (e.g. every load significant: a load
    the data cannot tell from zero is not counted as a load) -- inadmissible fits score
    ``inf``.  Ties go to the first (list the fits by increasing K: the simplest wins).
    """
    scores = [bic_of(f) if (admissible is None or admissible(f)) else np.inf for f in fits]
    return int(np.argmin(scores)), scores
