"""What the data determine: whether a fit's loads are supported by the data, and the number of loads K."""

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


#: a load is determined when its magnitude is at least this many sigmas from zero ...
DETERMINED_Z = 3.0
#: ... and its location's sigma at most this fraction of the rod
DETERMINED_S = 0.1


def undetermined_loads(loads, L, what="rod") -> str | None:
    """The first load of ``loads`` ``[(s [m], s_std [m], magnitude [N], magnitude_std [N]), ...]``
    (numbered from 1 in the given order) that the data do not determine, as a reason, or None:
    a magnitude within :data:`DETERMINED_Z` sigma of zero, or a location sigma above
    :data:`DETERMINED_S` of the length ``L`` [m] of the ``what`` (rods and tendon robots alike)."""
    for k, (_s, s_std, mag, mag_std) in enumerate(loads, start=1):
        if not (np.isfinite(mag_std) and mag >= DETERMINED_Z * mag_std):
            return f"load {k}: {mag:.3g} +- {mag_std:.2g} N is within {DETERMINED_Z:g} sigma of zero"
        if not (np.isfinite(s_std) and s_std <= DETERMINED_S * L):
            return f"load {k}: location sigma {s_std * 1e3:.3g} mm is more than {DETERMINED_S:.0%} of the {what}"
    return None
