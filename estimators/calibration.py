"""Each sensor's healthy statistics, fitted on training readings: what the peer test needs (issue 13).

The sensors of one muscle all measure that muscle's length, each through its own static map
(baseline and gain) and its own delay. Standardising each sensor by the mean and spread of its healthy
training readings removes any affine map, so the standardised readings ``z = (y - mean) / std`` of a
muscle's healthy sensors agree with each other up to noise and small delay differences, whatever the
leg does (free, held, pushed). A fault (a lost or offset baseline, a lost gain, a stuck, noisy or
stretched sensor) breaks that agreement for the sensors it hits; the world acting on the leg does not.

:class:`PeerCalibration` holds, per sensor (normalised reading units): the healthy mean and spread, the
healthy range (for a plausibility check), and a model of how far a healthy sensor strays from its
muscle's consensus, ``var = a + b (y / std)^2 + c rate^2``: a floor, noise proportional to the reading
(the sensors' noise is 0.4 % of the resistance), and the delay differences that grow with the muscle's
rate of change (``rate``: the median one-step change of the muscle's standardised readings). It also
holds the **postures**: the muscles' consensus vectors (each muscle's median standardised reading) seen
in training, thinned to points at least ``posture_radius`` apart. All muscles are moved by the same
joints, so a healthy leg's consensus vector, held, pushed or free, stays on that low-dimensional set
(one curve per knee angle on the one-joint models), while sensors of a muscle failing alike move its
coordinate off it. All of it is fitted from healthy readings alone: no angles, no inputs, no LSTM.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from estimators.normalization import ArrayList, as_list

#: Terms of the peer-residual variance model, in order: floor, level, rate.
SCALE_TERMS = ("floor", "level", "rate")


@dataclass(frozen=True, eq=False)
class PeerCalibration:
    """Per-sensor healthy statistics in normalised reading units (arrays of shape (S,) unless noted).

    Attributes:
        mean: Mean of the healthy training readings.
        std: Their standard deviation (> 0).
        low: Smallest healthy training reading.
        high: Largest healthy training reading.
        scale: (S, 3) coefficients (a, b, c) of the peer-residual variance, in standardised units:
            ``a + b (y / std)^2 + c rate^2`` (all >= 0, ``a + b > 0``).
        postures: (K, G) consensus vectors of the training readings, one column per muscle, thinned
            to points at least ``posture_radius`` apart (standardised units).
        posture_radius: The thinning radius.
        posture_scale: How far healthy consensus vectors lie from the postures: the 99th percentile of
            their distances on held-out healthy readings (standardised units; the unit of the
            detector's posture prior and back-off gate).
    """

    mean: np.ndarray
    std: np.ndarray
    low: np.ndarray
    high: np.ndarray
    scale: np.ndarray
    postures: np.ndarray
    posture_radius: float
    posture_scale: float = 0.0

    def __post_init__(self) -> None:
        for name in ("mean", "std", "low", "high", "scale"):
            arr = np.array(getattr(self, name), dtype=np.float32)
            if name == "scale":
                arr = arr.reshape(-1, len(SCALE_TERMS))
            else:
                arr = arr.reshape(-1)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        n = self.mean.shape[0]
        if any(getattr(self, k).shape[0] != n for k in ("std", "low", "high", "scale")):
            raise ValueError("peer calibration arrays must all have one entry per sensor")
        postures = np.array(self.postures, dtype=np.float32)
        if postures.ndim != 2 or len(postures) < 1 or not np.isfinite(postures).all():
            raise ValueError("peer calibration postures must be a finite (K, muscles) array with K >= 1")
        postures.setflags(write=False)
        object.__setattr__(self, "postures", postures)
        object.__setattr__(self, "posture_radius", float(self.posture_radius))
        object.__setattr__(self, "posture_scale", float(self.posture_scale) or float(self.posture_radius))
        if not (np.isfinite(self.posture_scale) and self.posture_scale > 0 and self.posture_radius > 0):
            raise ValueError("peer calibration posture radius and scale must be positive")
        finite = all(np.isfinite(getattr(self, k)).all() for k in ("mean", "std", "low", "high", "scale"))
        if not finite or not (self.std > 0).all() or (self.scale < 0).any() or not (self.scale[:, :2].sum(1) > 0).all():
            raise ValueError("peer calibration must be finite, with positive spreads and non-negative scale terms")
        if (self.low > self.high).any():
            raise ValueError("peer calibration: a sensor's healthy low lies above its high")

    @property
    def n_sensors(self) -> int:
        return int(self.mean.shape[0])

    @property
    def n_muscles(self) -> int:
        return int(self.postures.shape[1])

    @classmethod
    def fit(
        cls,
        y: ArrayList,
        groups: Sequence[slice],
        *,
        held_out: ArrayList | None = None,
        posture_radius: float = 0.05,
        max_postures: int = 2000,
    ) -> PeerCalibration:
        """Fit on healthy training readings (normalised units).

        Args:
            y: (T, S) normalised healthy readings, or a list of them (one per recording; the rate is
                never taken across two recordings). Non-finite and non-positive entries are left out.
            groups: One slice of sensor indices per muscle.
            held_out: Healthy readings not in ``y`` (the training runs' validation split) on which the
                posture scale is measured; None measures it on ``y`` (smaller: the postures came from it).
            posture_radius: Thinning radius of the postures (standardised units); doubled until at most
                ``max_postures`` remain.
            max_postures: Most postures kept (they cost a nearest-neighbour search per step).

        Raises:
            ValueError: If a sensor has fewer than 10 healthy readings, or ``groups`` do not cover the
                sensors.
        """
        ys = as_list(y, "y")
        if not ys:
            raise ValueError("no readings to fit the peer calibration on")
        s = ys[0].shape[1]
        covered = sorted(i for g in groups for i in range(s)[g])
        if covered != list(range(s)):
            raise ValueError(f"groups must cover each of the {s} sensors once")
        stacked = np.concatenate(ys)
        healthy = np.where(np.isfinite(stacked) & (stacked > 0), stacked, np.nan)
        counts = np.isfinite(healthy).sum(axis=0)
        if (counts < 10).any():
            raise ValueError(f"sensor(s) {np.flatnonzero(counts < 10).tolist()} have fewer than 10 healthy readings")
        mean, std = np.nanmean(healthy, axis=0), np.nanstd(healthy, axis=0)
        std = np.where(std > 1e-9, std, 1e-9)
        low, high = np.nanmin(healthy, axis=0), np.nanmax(healthy, axis=0)
        scale = np.zeros((s, len(SCALE_TERMS)))
        consensus = []
        for g in groups:
            res, level, rate = [], [], []
            for a in ys:
                h = np.where(np.isfinite(a) & (a > 0), a, np.nan)[:, g]
                z = (h - mean[g]) / std[g]
                c = np.nanmedian(z, axis=1)
                ok = np.isfinite(c)
                dz = np.diff(z, axis=0, prepend=z[:1])
                r = np.abs(np.nan_to_num(np.nanmedian(np.where(np.isfinite(dz), dz, np.nan), axis=1)))
                res.append((z - c[:, None])[ok])
                level.append((h / std[g])[ok])
                rate.append(r[ok])
            consensus.append(np.concatenate([np.nanmedian((a[:, g] - mean[g]) / std[g], axis=1) for a in ys]))
            res, level, rate = np.concatenate(res), np.concatenate(level), np.concatenate(rate)
            for j, k in enumerate(range(s)[g]):
                keep = np.isfinite(res[:, j]) & np.isfinite(level[:, j])
                design = np.stack([np.ones(keep.sum()), level[keep, j] ** 2, rate[keep] ** 2], axis=1)
                scale[k] = _nonnegative_lstsq(design, res[keep, j] ** 2)
        # A floor keeps a sensor that never strayed in training (a muscle of one sensor) from a zero scale.
        scale[:, 0] = np.maximum(scale[:, 0], 1e-6)
        vectors = np.stack(consensus, axis=1)
        vectors = vectors[np.isfinite(vectors).all(axis=1)]
        radius = float(posture_radius)
        postures = _thin(vectors, radius)
        while len(postures) > max_postures:
            radius *= 2.0
            postures = _thin(postures, radius)
        return cls(mean=mean, std=std, low=low, high=high, scale=scale, postures=postures, posture_radius=radius)

    def standardize(self, y: np.ndarray) -> np.ndarray:
        """Normalised readings to standardised units ``(y - mean) / std``."""
        return (np.asarray(y, dtype=np.float32) - self.mean) / self.std

    def peer_sigma(self, y: np.ndarray, rate: np.ndarray) -> np.ndarray:
        """(T, S) how far a healthy sensor strays from its muscle's consensus, in standardised units.

        Args:
            y: (T, S) normalised readings (finite).
            rate: (T, S) the rate of change of each sensor's muscle (standardised units per step).
        """
        a, b, c = self.scale[:, 0], self.scale[:, 1], self.scale[:, 2]
        lvl = np.asarray(y, dtype=np.float32) / self.std
        return np.sqrt(a + b * lvl * lvl + c * rate * rate).astype(np.float32, copy=False)

    def posture_distance(self, consensus: np.ndarray, known: np.ndarray) -> np.ndarray:
        """(T,) distance of each consensus vector to the nearest training posture, over known muscles.

        Args:
            consensus: (T, G) each muscle's consensus (standardised units).
            known: (T, G) bool, the muscles that count (a row with none is at distance 0).
        """
        out = np.empty(len(consensus), np.float32)
        for rows, terms in self._posture_terms(consensus, known):
            out[rows] = np.sqrt(sum(terms).min(axis=1))
        return out

    def posture_predictions(self, consensus: np.ndarray, known: np.ndarray) -> np.ndarray:
        """(T, G) each muscle's coordinate of the training posture nearest to the *other* known muscles.

        What the rest of the leg says a muscle should read: all muscles are moved by the same joints.
        NaN where no other muscle is known.
        """
        known = np.asarray(known, bool)
        out = np.empty(consensus.shape, np.float32)
        for rows, terms in self._posture_terms(consensus, known):
            total = sum(terms)
            for g, own in enumerate(terms):
                out[rows, g] = self.postures[np.argmin(total - own, axis=1), g]
        others = known.sum(axis=1, keepdims=True) - known
        return np.where(others > 0, out, np.nan).astype(np.float32)

    def _posture_terms(self, consensus: np.ndarray, known: np.ndarray):
        """Per block of rows: (rows, one (t, K) squared distance per muscle to every posture, 0 if unknown).

        Each row's numbers do not depend on the other rows (no matrix products, whose rounding does), so
        one streaming step gives exactly what the same row of a whole recording gives.
        """
        known = np.asarray(known, bool)
        c = np.where(known, consensus, 0.0).astype(np.float32)
        step = max(1, 262144 // max(1, self.postures.shape[0]))  # bounds the (rows, K) temporaries
        for i in range(0, len(c), step):
            rows = slice(i, i + step)
            every = known[rows].all()  # the usual streaming step: no term to zero
            terms = []
            for g in range(c.shape[1]):
                d = c[rows, g : g + 1] - self.postures[None, :, g]
                terms.append(d * d if every else np.where(known[rows, g : g + 1], d * d, np.float32(0.0)))
            yield rows, terms

    _ARRAYS = ("mean", "std", "low", "high", "scale", "postures")

    def to_state(self) -> dict[str, torch.Tensor]:
        """Plain tensors for an artifact."""
        state = {k: torch.from_numpy(np.array(getattr(self, k))) for k in self._ARRAYS}
        state["posture_radius"] = torch.tensor(self.posture_radius, dtype=torch.float64)
        state["posture_scale"] = torch.tensor(self.posture_scale, dtype=torch.float64)
        return state

    @classmethod
    def from_state(cls, state: dict[str, torch.Tensor]) -> PeerCalibration:
        """Rebuild from :meth:`to_state`."""
        arrays = {k: np.asarray(state[k].numpy()) for k in cls._ARRAYS}
        return cls(**arrays, posture_radius=float(state["posture_radius"]), posture_scale=float(state["posture_scale"]))


def _nonnegative_lstsq(design: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Least squares with every coefficient >= 0, by trying each subset of the (few) columns."""
    best, best_err = np.zeros(design.shape[1]), np.inf
    cols = range(design.shape[1])
    for k in range(1, design.shape[1] + 1):
        for subset in itertools.combinations(cols, k):
            sub = list(subset)
            coef, *_ = np.linalg.lstsq(design[:, sub], target, rcond=None)
            if (coef < 0).any():
                continue
            err = float(np.sum((design[:, sub] @ coef - target) ** 2))
            if err < best_err:
                best, best_err = np.zeros(design.shape[1]), err
                best[sub] = coef
    return best


def _thin(points: np.ndarray, radius: float) -> np.ndarray:
    """Greedy cover: the points in order, each kept if farther than ``radius`` from all kept so far."""
    kept = np.empty((0, points.shape[1]))
    for p in points:
        if not len(kept) or np.min(np.sum((kept - p) ** 2, axis=1)) > radius * radius:
            kept = np.vstack([kept, p])
    return kept
