"""The version of floclab's run estimator, importable without scipy.

Raised whenever what a run's summary says changes (window, settling test,
censoring rules: engine.analysis.observables). It is part of a run's content
key (service.store.reuse), so a run summarized by an older estimator is run
and summarized again rather than reused. 1: window 50..200 and an absolute
0.5-floc settling threshold; 2: window of the last three quarters, relative
settling test, fit asymptote, censored b, continuation until settled; 3: the
equilibrium estimate n_f_eq (an unsettled run's: its last quarter's mean).
"""

ANALYSIS_VERSION = 3
