"""Experiments on top of the world and the estimator: training, open-loop evaluation, closed-loop tracking.

This layer may import :mod:`estimators` and :mod:`policies`; the core of :mod:`testbed` never does.
"""
