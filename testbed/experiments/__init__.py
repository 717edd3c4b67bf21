"""Experiments on top of the world and the estimator: training, open-loop evaluation, closed-loop tracking.

This layer may import :mod:`estimators` and :mod:`policies`; the core of :mod:`testbed` never does.
Shared by every study: :mod:`~testbed.experiments.rollout` (the one loop over env steps),
:mod:`~testbed.experiments.envs` (the registered ids' factory: estimator specs, time limit) and
:mod:`~testbed.experiments.artifacts` (loading estimators found by :mod:`testbed.artifacts`).
"""
