"""Means, sample standard deviations, 95 % intervals and goal verdicts over trials or episode seeds.

One implementation for every report (`softleg reproduce`, `softleg ablate`, the tracking grid and the
benchmarks), so that a "met" means the same thing everywhere (issue 15).

**Spread**: the sample standard deviation (``ddof=1``); with 5 trials the population one understates
it by about 11 %.

**Intervals**: Student-t intervals of the mean, ``mean +- t_{0.975, n-1} * s / sqrt(n)``, not a
bootstrap. Why: with the 5-20 units our sets have, the percentile bootstrap is too narrow (it uses the
plug-in spread and normal-like quantiles: its interval is about 0.63 of the t-interval's width at
n = 5, 0.82 at n = 10 and 0.91 at n = 20, so it says "met" too often); the t-interval is exact for
normal data, close for the mildly skewed RMSEs here, needs no random draw (no seed to report, the same
interval every run) and is the same formula for a paired difference. A comparison of two rows
measured on the same units (two scenarios on the same trials, two controllers on the same episode
seeds) is **paired**: the interval is taken over the per-unit differences, which removes the spread
the two rows share.

**Verdicts** (:func:`verdict`): a goal "at most b" is *met* when the whole interval lies at or below
b, *missed* when the whole interval lies above it, and *undecided* when the interval straddles b (or
there are fewer than two units: no interval). "At least" mirrors it; "within [lo, hi]" is met when the
interval lies inside, missed when it lies wholly outside.

**Goals** (:class:`Goal`) are data: a text, a function from a lookup of per-unit values to the
:class:`Samples` it judges, an operator and a bound. Adding a goal to a report is one line, e.g.::

    Goal("PID with detection, healthy", lambda c: c("pid", "fd", "none"), "<=", 2.5, issue=11)
    Goal("Offset without detection over healthy", lambda c: c("pid", "nofd", "offset") - c("pid", "nofd", "none"),
         ">=", 5.0, issue=15)

A lookup that lacks a row (a controller not in the grid, a quick run without the 50 % sweep point)
raises ``KeyError``; the goal is then reported as "not measured" instead of failing the report.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Iterable, Mapping
from dataclasses import dataclass

import numpy as np

LEVEL = 0.95
VERDICTS = ("met", "missed", "undecided", "not measured")
OPS = ("<=", ">=", "within")


def finite(values: Iterable[float]) -> np.ndarray:
    """The finite values as a float array (NaN marks a metric undefined on a unit, e.g. F1 without faults)."""
    v = np.asarray([x for x in values if x is not None], dtype=float)
    return v[np.isfinite(v)]


def sample_std(values: Iterable[float]) -> float:
    """Sample standard deviation (ddof=1) of the finite values; NaN for fewer than two."""
    v = finite(values)
    return float(np.std(v, ddof=1)) if v.size >= 2 else float("nan")


def mean_std(values: Iterable[float]) -> tuple[float, float]:
    """(mean, sample std) of the finite values; NaN where undefined."""
    v = finite(values)
    return (float(v.mean()) if v.size else float("nan")), sample_std(v)


@dataclass(frozen=True)
class Interval:
    """A mean with its sample std and two-sided t-interval over ``n`` units."""

    mean: float
    lo: float
    hi: float
    std: float
    n: int
    level: float = LEVEL

    def fmt(self, digits: int = 2, scale: float = 1.0, unit: str = "") -> str:
        """``mean [lo, hi]`` (``—`` if there is no value; ``mean [n = 1]`` without an interval)."""
        if self.n == 0 or not math.isfinite(self.mean):
            return "—"
        m = f"{scale * self.mean:.{digits}f}"
        if not (math.isfinite(self.lo) and math.isfinite(self.hi)):
            return f"{m}{unit} [n = {self.n}]"
        return f"{m} [{scale * self.lo:.{digits}f}, {scale * self.hi:.{digits}f}]{unit}"

    def fmt_std(self, digits: int = 2, scale: float = 1.0, unit: str = "") -> str:
        """``mean ± sample std`` (the paper's protocol tables)."""
        if self.n == 0 or not math.isfinite(self.mean):
            return "—"
        std = 0.0 if self.n == 1 else self.std
        return f"{scale * self.mean:.{digits}f} ± {scale * std:.{digits}f}{unit}"


def t_interval(values: Iterable[float], level: float = LEVEL) -> Interval:
    """The mean of the finite ``values`` with its ``level`` Student-t interval (sample std, n - 1 dof)."""
    v = finite(values)
    n = int(v.size)
    if n == 0:
        nan = float("nan")
        return Interval(nan, nan, nan, nan, 0, level)
    mean = float(v.mean())
    if n == 1:
        return Interval(mean, -math.inf, math.inf, float("nan"), 1, level)
    from scipy.stats import t

    std = float(np.std(v, ddof=1))
    half = float(t.ppf(0.5 + level / 2, n - 1)) * std / math.sqrt(n)
    return Interval(mean, mean - half, mean + half, std, n, level)


class Samples:
    """Per-unit values (unit: a trial index or an episode seed), with paired arithmetic.

    ``a - b`` of two Samples is the per-unit difference; both must hold the same units (a paired
    comparison needs every unit measured in both rows). A scalar combines with every unit.
    """

    def __init__(self, values: Mapping[Hashable, float], label: str = "") -> None:
        self.values = {k: float(v) for k, v in values.items()}
        self.label = label

    def _pair(self, other: Samples | float, op: Callable[[float, float], float], sym: str) -> Samples:
        if isinstance(other, Samples):
            if set(other.values) != set(self.values):
                raise ValueError(
                    f"a paired comparison needs the same units in both rows: {self.label or 'left'} has "
                    f"{sorted(self.values)}, {other.label or 'right'} {sorted(other.values)}"
                )
            out = {k: op(v, other.values[k]) for k, v in self.values.items()}
            return Samples(out, f"({self.label} {sym} {other.label})")
        return Samples({k: op(v, float(other)) for k, v in self.values.items()}, f"({self.label} {sym} {other:g})")

    def __sub__(self, other: Samples | float) -> Samples:
        return self._pair(other, lambda a, b: a - b, "-")

    def __add__(self, other: Samples | float) -> Samples:
        return self._pair(other, lambda a, b: a + b, "+")

    def __mul__(self, other: float) -> Samples:
        return self._pair(other, lambda a, b: a * b, "*")

    __rmul__ = __mul__

    def interval(self, level: float = LEVEL) -> Interval:
        """The t-interval of the mean over the units (non-finite values left out)."""
        return t_interval(self.values.values(), level)

    def __len__(self) -> int:
        return len(self.values)

    def __repr__(self) -> str:
        return f"Samples({self.label!r}, n={len(self)})"


def verdict(interval: Interval, op: str, bound: float | tuple[float, float]) -> str:
    """``met``, ``missed`` or ``undecided`` (the interval straddles the bound); see the module docstring."""
    if op not in OPS:
        raise ValueError(f"unknown goal operator {op!r}; valid: {', '.join(OPS)}")
    if interval.n == 0 or not math.isfinite(interval.mean):
        return "not measured"
    # A bound met to the last bit (two rows equal on every unit: a difference of exactly 0) is met; float
    # noise of the mean must not turn it into "undecided".
    eps = 1e-9
    lo, hi = interval.lo + eps, interval.hi - eps
    if op == "<=":
        return "met" if hi <= bound else "missed" if lo > bound else "undecided"
    if op == ">=":
        return "met" if lo >= bound else "missed" if hi < bound else "undecided"
    a, b = bound  # type: ignore[misc]
    if a <= lo and hi <= b:
        return "met"
    return "missed" if hi < a or lo > b else "undecided"


Lookup = Callable[..., Samples]


def combine(verdicts: Iterable[str]) -> str:
    """One verdict for a goal of several parts: missed if any part is, met if all are, else undecided."""
    v = [x for x in verdicts if x != "not measured"]
    if not v:
        return "not measured"
    return "missed" if "missed" in v else "met" if all(x == "met" for x in v) else "undecided"


@dataclass(frozen=True)
class Goal:
    """A goal a report checks: ``quantity(lookup) op bound``, judged on the quantity's t-interval.

    Attributes:
        text: What is measured, as the report states it (the bound is appended).
        quantity: From the report's lookup to the per-unit values judged: one :class:`Samples` (a
            row, or a paired difference of rows), or a dict of named Samples for a goal that must
            hold for each part ("each 30 % fault ..."; see :func:`combine`).
        op: ``<=`` (at most), ``>=`` (at least) or ``within`` (``bound`` is ``(lo, hi)``).
        bound: The goal's number.
        issue: The issue that set the goal.
        unit: Unit of the quantity in the report line (``deg``, ``%``, ``""``).
        scale: Factor applied for display (100 for shares shown in %).
        digits: Decimals shown.
    """

    text: str
    quantity: Callable[[Lookup], Samples | Mapping[str, Samples]]
    op: str
    bound: float | tuple[float, float]
    issue: int | str | None = None
    unit: str = "deg"
    scale: float = 1.0
    digits: int = 2

    def __post_init__(self) -> None:
        if self.op not in OPS:
            raise ValueError(f"unknown goal operator {self.op!r}; valid: {', '.join(OPS)}")

    def bound_text(self) -> str:
        s, u = self.scale, self._unit()
        if self.op == "within":
            a, b = self.bound  # type: ignore[misc]
            return f"within [{s * a:+g}, {s * b:+g}]{u}"
        word = "at most" if self.op == "<=" else "at least"
        return f"{word} {s * self.bound:g}{u}"  # type: ignore[operator]

    def _unit(self) -> str:
        return f" {self.unit}" if self.unit else ""


_WORD = {"met": "met", "missed": "**missed**", "undecided": "*undecided*", "not measured": "not measured"}


@dataclass(frozen=True)
class GoalResult:
    """A goal checked: each part's interval and verdict, the combined verdict (or why not measured)."""

    goal: Goal
    parts: dict[str, tuple[Interval, str]]
    verdict: str
    reason: str = ""

    def line(self) -> str:
        """One markdown bullet: ``- [issue N] text (bound): mean [lo, hi] deg, n = 20: **verdict**.``"""
        g = self.goal
        tag = f"[issue {g.issue}] " if g.issue is not None else ""
        if not self.parts:
            return f"- {tag}{g.text} ({g.bound_text()}): not measured ({self.reason})."
        if list(self.parts) == [""]:
            iv, _ = self.parts[""]
            value = iv.fmt(g.digits, g.scale, g._unit())
            return f"- {tag}{g.text} ({g.bound_text()}): {value}, n = {iv.n}: {_WORD[self.verdict]}."
        cells = "; ".join(
            f"{name} {iv.fmt(g.digits, g.scale, g._unit())} {_WORD[v]}" for name, (iv, v) in self.parts.items()
        )
        n = max(iv.n for iv, _ in self.parts.values())
        return f"- {tag}{g.text} ({g.bound_text()}, each): {cells}; n = {n}: {_WORD[self.verdict]}."


def check_goal(goal: Goal, lookup: Lookup) -> GoalResult:
    """Judge one goal on ``lookup``; a missing row (``KeyError``) makes it "not measured"."""
    try:
        q = goal.quantity(lookup)
    except KeyError as exc:
        return GoalResult(goal, {}, "not measured", f"no {exc.args[0]} in this run")
    items = q.items() if isinstance(q, Mapping) else [("", q)]
    parts = {}
    for name, samples in items:
        iv = samples.interval()
        parts[str(name)] = (iv, verdict(iv, goal.op, goal.bound))
    if not parts:
        return GoalResult(goal, {}, "not measured", "no part in this run")
    return GoalResult(goal, parts, combine(v for _, v in parts.values()))


def check(goals: Iterable[Goal], lookup: Lookup) -> list[GoalResult]:
    """Every goal judged on ``lookup`` (see :func:`check_goal`)."""
    return [check_goal(g, lookup) for g in goals]


def goal_section(results: list[GoalResult], title: str, preamble: str) -> list[str]:
    """A report section: title, the preamble, one bullet per goal and a count of the verdicts."""
    counts = {v: sum(r.verdict == v for r in results) for v in VERDICTS}
    summary = ", ".join(f"{counts[v]} {v}" for v in VERDICTS if counts[v])
    return ["", f"## {title}", "", preamble, "", *(r.line() for r in results), "", f"Verdicts: {summary or 'none'}."]
