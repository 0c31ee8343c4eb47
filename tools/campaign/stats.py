"""The one statistics helper of campaigns and reports: mean and standard error of the mean.

The standard error of one sample is undefined: :func:`mean_sem` gives NaN for it (summary.json
writes ``null``, the tables "–", the figures draw no error bar), never 0.0, which would claim
a measurement without scatter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


def mean_sem(xs: Sequence[float]) -> tuple[float, float]:
    """(mean, standard error of the mean) of xs: the sample standard deviation (n - 1) over
    sqrt(n). No sample: (NaN, NaN); one sample: (x, NaN)."""
    n = len(xs)
    if n == 0:
        return math.nan, math.nan
    m = math.fsum(xs) / n
    if n == 1:
        return m, math.nan
    var = math.fsum((x - m) ** 2 for x in xs) / (n - 1)
    return m, math.sqrt(var / n)
