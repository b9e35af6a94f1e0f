"""Tick labels of log axes that a reader can read, for every figure floclab draws.

matplotlib labels the minor ticks (2, 3, 4, 6 x 10^k) of a log axis that
spans about a decade or less, and in a 4-inch panel "2 x 10^-4" and
"3 x 10^-4" run into each other. :func:`readable_log_axes` labels only the
decades where two or more are in view, else 1, 2 and 5 of each decade,
else (an axis within a factor of about 2.5) round plain numbers, so that
every log axis carries at least two labels and no two overlap
(tests/service/web/report/test_report_views.py checks both on the rendered figures).
Only matplotlib is imported here: the report's figures use it without
loading the analysis.
"""

from __future__ import annotations

import math

from matplotlib.axes import Axes
from matplotlib.axis import Axis
from matplotlib.ticker import (
    FormatStrFormatter,
    LogFormatterSciNotation,
    LogLocator,
    MaxNLocator,
    NullFormatter,
)

#: tick rules tried in turn: the first that puts two ticks or more on the axis
#: is used (labels on decades; on 1, 2 and 5 of each decade)
_SUBS = ((1.0,), (1.0, 2.0, 5.0))


def _ticks_within(lo: float, hi: float, subs: tuple[float, ...]) -> int:
    """How many of the ticks s x 10^k (s in subs) fall in [lo, hi]."""
    first, last = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
    return sum(lo <= s * 10.0**k <= hi for k in range(first, last + 1) for s in subs)


def readable_log_axis(axis: Axis) -> None:
    """Major ticks and labels of one log axis by the rule above (view limits final).

    Counted here rather than asked of matplotlib's LogLocator, which quietly
    turns linear when its ticks would leave one or none in view.
    """
    lo, hi = sorted(axis.get_view_interval())
    if not (lo > 0 and math.isfinite(hi) and hi > lo):
        return
    for subs in _SUBS:
        if _ticks_within(lo, hi, subs) >= 2:
            axis.set_major_locator(LogLocator(base=10.0, subs=subs))
            # every major tick labelled (matplotlib would thin the 2 and 5 out again)
            axis.set_major_formatter(
                LogFormatterSciNotation(
                    base=10.0, labelOnlyBase=False, minor_thresholds=(math.inf, math.inf)
                )
            )
            break
    else:  # within a factor of about 2.5: plain numbers at round values
        axis.set_major_locator(MaxNLocator(nbins=4))
        axis.set_major_formatter(FormatStrFormatter("%g"))
    axis.set_minor_formatter(NullFormatter())


def readable_log_axes(ax: Axes) -> None:
    """:func:`readable_log_axis` for each log axis of ``ax``, after its data are drawn."""
    ax.autoscale_view()
    if ax.get_xscale() == "log":
        readable_log_axis(ax.xaxis)
    if ax.get_yscale() == "log":
        readable_log_axis(ax.yaxis)
