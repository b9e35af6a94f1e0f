"""Tick labels of log axes that a reader can read, for every figure floclab draws.

matplotlib labels the minor ticks (2, 3, 4, 6 x 10^k) of a log axis that
spans about a decade or less, and in a 4-inch panel "2 x 10^-4" and
"3 x 10^-4" run into each other. :func:`readable_log_axes` labels only the
decades of a wide axis, 1, 2 and 5 of each decade of a narrow one (every
integer of it where those give fewer than two ticks) and round plain numbers
on an axis narrower still, so that every log axis carries at least two
labels and no two overlap
(tests/service/test_report_views.py checks both on the rendered figures).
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

#: a log axis spanning fewer decades than this gets ticks at 1, 2 and 5 of each
#: decade; a wider one at the decades only
FEW_DECADES = 1.5


def readable_log_axis(axis: Axis) -> None:
    """Major ticks and labels of one log axis by the rule above (view limits final)."""
    lo, hi = sorted(axis.get_view_interval())
    if not (lo > 0 and math.isfinite(hi) and hi > lo):
        return
    wide = math.log10(hi / lo) >= FEW_DECADES
    for subs in ((1.0,),) if wide else ((1.0, 2.0, 5.0), tuple(float(k) for k in range(1, 10))):
        locator = LogLocator(base=10.0, subs=subs)
        if wide or sum(lo <= t <= hi for t in locator.tick_values(lo, hi)) >= 2:
            axis.set_major_locator(locator)
            # every major tick labelled (matplotlib would thin the 2 and 5 out again)
            axis.set_major_formatter(
                LogFormatterSciNotation(
                    base=10.0, labelOnlyBase=False, minor_thresholds=(math.inf, math.inf)
                )
            )
            break
    else:  # within a factor of about 2: plain numbers at round values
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
