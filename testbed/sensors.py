"""Soft resistive strain sensors on the muscles (paper 2.2.2, SPEC §2).

Each sensor ``k`` on muscle ``j`` turns that muscle's length into a resistance in kOhm::

    muscle length l ──► sensor length L_s ──► strain ε [%] ──► 2nd-order delay ε_d ──► R = b·ε_d² + R_b
        ──► sampled at 10 Hz ──► + Gaussian noise (std 0.4 % of R) = raw ──► causal 3 Hz low-pass = reading

Decisions (SPEC §2 leaves these open):

- **Mounting and strain.** A sensor is mounted taut along its muscle with a small pre-stretch at the
  muscle's shortest length ``l_min`` over the range of motion, and follows the muscle's length change:
  ``L_s = rest_length + prestrain + (l - l_min)`` and ``ε = 100·(L_s - rest_length)/rest_length``. So
  ``ε >= 100·prestrain/rest_length = 5 %`` for every ``l >= l_min``: the sensor never goes slack. The
  sensor length, not the muscle length, is what the paper's Stretch fault stretches.
- **Delay discretization.** Eq. 5 (``ε̈_d + 2ζω_n ε̇_d + ω_n² ε_d = ω_n² ε``) is integrated exactly at the
  fine rate (K instants per 0.1 s interval) with a *first-order hold*: the strain is taken as linear
  between consecutive fine instants, and the 2x2 state space (plus the hold) is discretized by a matrix
  exponential per sensor. FOH is exact for piecewise-linear strain and has no half-step lag (ZOH would
  delay the sensor by h/2). The K fine steps of one interval are composed once into a block map
  (``x_k = Ψ x_{k-1} + Σ_i G_i ε_i``), which is the same linear map as stepping K times and lets the
  chain run at 10 Hz; :func:`delay_response` steps at the fine rate and is the reference for tests.
- **Initial state.** The delay starts at rest at the first strain (``ε_d = ε``, ``ε̇_d = 0``) at time 0,
  and the filter starts at the steady state of the first raw sample, so there is no start-up transient.
- **Randomness.** The per-sensor parameters come from ``default_rng([seed, _PARAMS_TAG])``: the same seed
  is the same physical leg with the same sensors across collection, training and evaluation, whatever
  the recording length. Noise comes from a separate stream ``default_rng([seed, _NOISE_TAG(, noise_seed)])``
  that draws one standard normal per sensor and sample, for every sensor, so which sensors are faulty
  never changes the noise of the others.
- **Negative delayed strain.** The delay overshoots (ζ ≈ 0.31, about 36 %), so a fast shortening can
  briefly take ε_d below zero; eq. 6 then still gives ΔR = b·ε_d² >= 0, as in the paper's model.

Faults act at their physical place in this chain (sensor length, resistance parameters, raw reading)
through a fault state object built by :meth:`testbed.faults.FaultSchedule.start`. This module never
imports :mod:`testbed.faults` (which imports this one): a schedule is passed in as any object with the
:class:`FaultSource` methods and asked to ``start``.

A recording's sensors are described by a :class:`SensorConfig` (the leg's seed, sensors per muscle,
shortest muscle lengths, starting lengths, noise seed, model numbers), stored as a plain dict in
``meta["sensors"]`` so that any recording can be recomputed, with or without faults, from the file
alone; :func:`sense_recording` is the one function that runs it over a recording.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import scipy.linalg
import scipy.signal

from testbed.models import load_model
from testbed.recording import Recording

# Fixed tags that separate this module's random streams from any other use of the leg's seed.
_PARAMS_TAG = 0x53454E53  # "SENS"
_NOISE_TAG = 0x4E4F4953  # "NOIS"

# Rows processed at once by the batch path; bounds memory to a few MB whatever the recording length.
_CHUNK = 2048


class SensorError(ValueError):
    """Input the sensor chain cannot use; the message names the argument and the expected shape."""


class FaultState(Protocol):
    """What the chain asks of a running fault schedule (:class:`testbed.faults.FaultState` is one)."""

    def has_stage(self, stage: str) -> bool: ...

    def apply(self, stage: str, values: Any, t: np.ndarray) -> None: ...

    def may_act(self, t0: float, t1: float) -> bool: ...

    def mask(self, t: np.ndarray, out: np.ndarray | None = None) -> np.ndarray: ...

    def to_dict(self) -> list[dict[str, Any]]: ...


class FaultSource(Protocol):
    """What the chain asks of a fault schedule (:class:`testbed.faults.FaultSchedule` is one)."""

    def start(self, n_sensors: int, seed: int | np.random.Generator) -> FaultState: ...

    def to_dict(self) -> dict[str, Any]: ...


# --------------------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class SensorParams:
    """Every number of the sensor model, in one place (paper 2.2.2, SPEC §2).

    Attributes:
        b_quad: Nominal quadratic coefficient of eq. 6, kOhm per %².
        zeta: Nominal damping ratio of the delay (eq. 5).
        omega_n: Nominal natural frequency of the delay, rad/s.
        r_baseline: Nominal baseline resistance (eq. 7), kOhm.
        spread: Each of the four parameters above is drawn per sensor, independently, uniform within
            ±spread (a fraction) around its nominal value.
        noise: Gaussian noise standard deviation as a fraction of the resistance.
        rest_length: Resting length of a sensor, m.
        prestrain: Pre-stretch of a sensor at its muscle's shortest length, m (keeps ε > 0).
        length_tolerance: How far (m) a muscle may come below its ``l_min`` before it is an error.
            PyBullet joint limits are soft, so a muscle can pass its geometric shortest length by a
            little; within this tolerance (a tenth of the prestrain) the strain stays positive.
        sample_rate: Sensor sampling rate, Hz.
        cutoff: Low-pass cutoff, Hz.
        filter_order: Butterworth order of the low-pass.
    """

    b_quad: float = 1.189e-2
    zeta: float = 0.3087
    omega_n: float = 3.587
    r_baseline: float = 30.00
    spread: float = 0.20
    noise: float = 0.004
    rest_length: float = 0.20
    prestrain: float = 0.01
    length_tolerance: float = 1e-3
    sample_rate: float = 10.0
    cutoff: float = 3.0
    filter_order: int = 2

    def __post_init__(self) -> None:
        positive = ("b_quad", "zeta", "omega_n", "r_baseline", "rest_length", "sample_rate", "cutoff")
        for name in positive:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise SensorError(f"SensorParams.{name} must be a positive number, got {value!r}")
        for name in ("noise", "prestrain", "length_tolerance"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise SensorError(f"SensorParams.{name} must be >= 0, got {value!r}")
        if not 0 <= self.spread < 1:
            raise SensorError(f"SensorParams.spread must be in [0, 1), got {self.spread!r}")
        if self.cutoff >= self.sample_rate / 2:
            raise SensorError(
                f"SensorParams.cutoff ({self.cutoff} Hz) must be below the Nyquist frequency "
                f"({self.sample_rate / 2} Hz)"
            )
        if not (isinstance(self.filter_order, int) and self.filter_order >= 1):
            raise SensorError(f"SensorParams.filter_order must be a positive int, got {self.filter_order!r}")

    @property
    def dt(self) -> float:
        """Sample interval, s."""
        return 1.0 / self.sample_rate


def check_counts(muscles: Sequence[str], counts: Sequence[int]) -> tuple[tuple[str, ...], tuple[int, ...]]:
    """Validate which muscle each sensor sits on: one count >= 1 per unique muscle name.

    The sensors of one muscle are contiguous, in muscle order (the estimator library's
    ``estimators.SensorLayout`` is the same description as a class; the core keeps it as plain data).

    Returns:
        ``(muscles, counts)`` as tuples.
    """
    muscles, counts = tuple(muscles), tuple(counts)
    if not muscles:
        raise SensorError("sensors need at least one muscle")
    if len(counts) != len(muscles):
        raise SensorError(
            f"{len(counts)} sensor counts for {len(muscles)} muscles {list(muscles)}; give one count per muscle"
        )
    if len(set(muscles)) != len(muscles) or not all(isinstance(m, str) and m for m in muscles):
        raise SensorError(f"muscles must be unique non-empty names, got {list(muscles)}")
    for muscle, count in zip(muscles, counts, strict=True):
        if not (isinstance(count, (int, np.integer)) and not isinstance(count, bool) and count >= 1):
            raise SensorError(f"sensor count for muscle {muscle!r} must be an int >= 1, got {count!r}")
    return muscles, tuple(int(c) for c in counts)


@dataclass(frozen=True, eq=False)
class SensorCoefficients:
    """The drawn parameters of every sensor, (S,) arrays (one physical set of sensors)."""

    b_quad: np.ndarray
    zeta: np.ndarray
    omega_n: np.ndarray
    r_baseline: np.ndarray

    @property
    def n_sensors(self) -> int:
        return int(self.b_quad.shape[0])


@dataclass(frozen=True, eq=False)
class ResistanceParams:
    """The static strain-to-resistance map at a set of instants: what parameter faults act on.

    Attributes:
        b_quad: (n, k) quadratic coefficient, kOhm per %².
        r_baseline: (n, k) baseline resistance, kOhm.
    """

    b_quad: np.ndarray
    r_baseline: np.ndarray


def _check_seed(seed: Any, name: str = "seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SensorError(f"{name} must be a non-negative int, got {seed!r}")
    return int(seed)


def draw_coefficients(n_sensors: int, seed: int, params: SensorParams = SensorParams()) -> SensorCoefficients:
    """Draw each sensor's b_quad, ζ, ω_n and R_baseline, independently uniform within ±spread.

    Sensor ``k`` gets the same values whatever ``n_sensors`` is (draws are taken sensor by sensor).

    Args:
        n_sensors: Number of sensors S.
        seed: The leg's seed; the same seed gives the same sensors.
        params: Nominal values and spread.

    Returns:
        The (S,) coefficient arrays.
    """
    seed = _check_seed(seed)
    rng = np.random.default_rng([seed, _PARAMS_TAG])
    factors = 1.0 + rng.uniform(-params.spread, params.spread, size=(int(n_sensors), 4))
    nominal = np.array([params.b_quad, params.zeta, params.omega_n, params.r_baseline])
    values = factors * nominal
    return SensorCoefficients(*(np.ascontiguousarray(values[:, i]) for i in range(4)))


# ----------------------------------------------------------------------------------------- strain
def sensor_length(lengths: np.ndarray, l_min: np.ndarray, params: SensorParams = SensorParams()) -> np.ndarray:
    """Length of a sensor mounted on each muscle: ``rest_length + prestrain + (l - l_min)``, in m.

    Args:
        lengths: (..., M) muscle lengths, m.
        l_min: (M,) each muscle's shortest length over the range of motion, m.
        params: Rest length and prestrain.

    Returns:
        (..., M) sensor lengths, m.
    """
    return params.rest_length + params.prestrain + (lengths - l_min)


def strain(sensor_lengths: np.ndarray, params: SensorParams = SensorParams()) -> np.ndarray:
    """Strain in % of a sensor of length ``L_s``: ``100·(L_s - rest_length)/rest_length``."""
    return 100.0 * (sensor_lengths - params.rest_length) / params.rest_length


def check_lengths(
    lengths: np.ndarray,
    l_min: np.ndarray,
    params: SensorParams,
    name: str,
    muscles: Sequence[str] | None = None,
) -> None:
    """Raise :class:`SensorError` if any length is NaN/inf or more than the tolerance below ``l_min``."""
    if ((lengths >= l_min - params.length_tolerance) & (lengths < np.inf)).all():  # one pass when all is well
        return
    finite = np.isfinite(lengths)
    if not finite.all():
        where = np.argwhere(~finite)[0]
        raise SensorError(f"{name} contains NaN or infinite lengths (first at index {tuple(where.tolist())})")
    short = lengths < l_min - params.length_tolerance
    if short.any():
        where = tuple(np.argwhere(short)[0].tolist())
        m = where[-1]
        label = muscles[m] if muscles is not None else f"#{m}"
        raise SensorError(
            f"{name}: muscle {label} length {lengths[where]:.6f} m at index {where} is below its shortest "
            f"length l_min = {l_min[m]:.6f} m (tolerance {params.length_tolerance} m); l_min must be the "
            "shortest length over the range of motion"
        )


# ------------------------------------------------------------------------------------------ delay
@dataclass(frozen=True, eq=False)
class FineDelay:
    """Exact FOH discretization of eq. 5 at step ``h``: ``x_{n+1} = phi x_n + g0 u_n + g1 u_{n+1}``.

    ``x = (ε_d, ε̇_d)``; arrays are per sensor: ``phi`` (2, 2, S), ``g0`` and ``g1`` (2, S).
    """

    h: float
    phi: np.ndarray
    g0: np.ndarray
    g1: np.ndarray


@dataclass(frozen=True, eq=False)
class BlockDelay:
    """K fine FOH steps composed: ``x_k = psi x_{k-1} + Σ_{i=0..K} gains[i] u_i``.

    ``u_0`` is the strain at the previous sample instant, ``u_1..u_K`` the K fine strains of the interval.
    ``psi`` (2, 2, S), ``gains`` (K + 1, 2, S).
    """

    k: int
    psi: np.ndarray
    gains: np.ndarray


def discretize_delay(zeta: np.ndarray, omega_n: np.ndarray, h: float) -> FineDelay:
    """Discretize eq. 5 exactly for a strain that is linear between instants ``h`` apart (first-order hold).

    The state ``x = (ε_d, ε̇_d)`` obeys ``ẋ = A x + B u`` with ``A = [[0, 1], [-ω_n², -2ζω_n]]``,
    ``B = [0, ω_n²]`` (gain K = 1). With ``u`` linear over a step, ``(x, u, u̇)`` is an autonomous linear
    system whose matrix exponential gives ``phi = e^{Ah}``, ``Γ1 = ∫e^{Aτ}dτ B`` and the ramp term ``Γ2``;
    then ``g0 = Γ1 - Γ2`` and ``g1 = Γ2``.

    Args:
        zeta: (S,) damping ratios.
        omega_n: (S,) natural frequencies, rad/s.
        h: Step, s.

    Returns:
        The per-sensor discrete-time coefficients.
    """
    zeta, omega_n = np.asarray(zeta, float), np.asarray(omega_n, float)
    n = zeta.shape[0]
    aug = np.zeros((n, 4, 4))
    aug[:, 0, 1] = 1.0
    aug[:, 1, 0] = -(omega_n**2)
    aug[:, 1, 1] = -2.0 * zeta * omega_n
    aug[:, 1, 2] = omega_n**2
    aug[:, 2, 3] = 1.0
    expm = scipy.linalg.expm(aug * h)
    phi = np.ascontiguousarray(np.moveaxis(expm[:, :2, :2], 0, -1))
    gamma1 = expm[:, :2, 2].T
    gamma2 = expm[:, :2, 3].T / h
    return FineDelay(h=h, phi=phi, g0=np.ascontiguousarray(gamma1 - gamma2), g1=np.ascontiguousarray(gamma2))


def lift_delay(fine: FineDelay, k: int) -> BlockDelay:
    """Compose ``k`` fine steps into one sample-interval map (see :class:`BlockDelay`)."""
    n = fine.phi.shape[-1]
    psi = np.broadcast_to(np.eye(2)[:, :, None], (2, 2, n)).copy()
    gains = np.zeros((k + 1, 2, n))
    for j in range(k):
        psi = np.einsum("ijs,jks->iks", fine.phi, psi)
        gains = np.einsum("ijs,ujs->uis", fine.phi, gains)
        gains[j] += fine.g0
        gains[j + 1] += fine.g1
    return BlockDelay(k=k, psi=psi, gains=gains)


def delay_response(eps: np.ndarray, eps0: np.ndarray, zeta: np.ndarray, omega_n: np.ndarray, h: float) -> np.ndarray:
    """Delayed strain at every fine instant, stepping eq. 5 one fine step at a time (the reference path).

    Args:
        eps: (N, S) strain at instants ``h, 2h, ..., N·h``.
        eps0: (S,) strain at time 0, where the delay starts at rest (``ε_d = eps0``, ``ε̇_d = 0``).
        zeta: (S,) damping ratios.
        omega_n: (S,) natural frequencies, rad/s.
        h: Step, s.

    Returns:
        (N, S) delayed strain ε_d at the same instants.
    """
    eps = np.asarray(eps, float)
    fine = discretize_delay(zeta, omega_n, h)
    e, v, u_prev = np.array(eps0, float), np.zeros_like(eps0, dtype=float), np.array(eps0, float)
    (p00, p01), (p10, p11) = fine.phi
    out = np.empty_like(eps)
    for n in range(eps.shape[0]):
        u = eps[n]
        e, v = (
            p00 * e + p01 * v + fine.g0[0] * u_prev + fine.g1[0] * u,
            p10 * e + p11 * v + fine.g0[1] * u_prev + fine.g1[1] * u,
        )
        out[n] = e
        u_prev = u
    return out


def resistance(eps_d: np.ndarray, b_quad: np.ndarray, r_baseline: np.ndarray) -> np.ndarray:
    """Eqs. 6–7 with the linear and constant terms 0: ``R = b_quad·ε_d² + R_baseline`` in kOhm."""
    return b_quad * eps_d**2 + r_baseline


# ----------------------------------------------------------------------------------------- filter
def lowpass(params: SensorParams = SensorParams()) -> tuple[np.ndarray, np.ndarray]:
    """Butterworth low-pass coefficients ``(b, a)`` at the sensor sample rate."""
    b, a = scipy.signal.butter(params.filter_order, params.cutoff, btype="low", fs=params.sample_rate)
    return b, a


def filter_readings(raw: np.ndarray, params: SensorParams = SensorParams()) -> np.ndarray:
    """Causal low-pass (3 Hz at 10 Hz) of raw resistance, as on the robot: never ``filtfilt``.

    The filter starts at the steady state of the first sample, so a constant input gives a constant
    output from the first sample on. A sensor zeroed over the whole recording stays exactly 0.

    Args:
        raw: (T,) or (T, S) raw resistance, time along axis 0.
        params: Cutoff, order and sample rate.

    Returns:
        Filtered readings, same shape.
    """
    raw = np.asarray(raw, dtype=float)
    if raw.ndim not in (1, 2) or raw.shape[0] == 0:
        raise SensorError(f"raw has shape {raw.shape}, expected (T,) or (T, S) with T >= 1")
    if not np.isfinite(raw).all():
        raise SensorError("raw contains NaN or infinite values; a causal IIR would spread them forever")
    b, a = lowpass(params)
    zi = scipy.signal.lfilter_zi(b, a)
    zi = zi[:, None] * raw[0] if raw.ndim == 2 else zi * raw[0]
    out, _ = scipy.signal.lfilter(b, a, raw, axis=0, zi=zi)
    return out


# ------------------------------------------------------------------------------------------ array
@dataclass(frozen=True, eq=False)
class SensorOutput:
    """What a batch run of the sensor array produced.

    Attributes:
        raw: (T, S) raw resistance after noise (and faults), kOhm.
        readings: (T, S) causal low-pass of ``raw``, kOhm.
        fault_mask: (T, S) bool, True where a sensor was under a fault at that sample.
        faults: The fault state that ran (chosen sensors, per-event draws), or None.
    """

    raw: np.ndarray
    readings: np.ndarray
    fault_mask: np.ndarray
    faults: FaultState | None = None


@dataclass(eq=False)
class _ChainState:
    """Everything that carries over from one sample to the next, for L legs (one row each).

    One leg's :class:`SensorArray` is a batch of one: the same code steps one leg or many.
    """

    e: np.ndarray  # (L, S) delayed strain
    v: np.ndarray  # (L, S) its rate
    u_prev: np.ndarray  # (L, S) strain at the last fine instant
    noise_rng: list[np.random.Generator]  # per leg
    faults: list[FaultState | None]  # per leg
    k: np.ndarray  # (L,) samples done
    zf: np.ndarray  # (order, L, S) filter state, set at a leg's first sample
    fresh: np.ndarray  # (L,) bool: no sample yet since the reset (the filter starts at the first)
    mask: np.ndarray  # (L, S) fault mask of the last sample

    @classmethod
    def empty(cls, n_legs: int, n_sensors: int, order: int) -> _ChainState:
        z = np.zeros((n_legs, n_sensors))
        return cls(
            e=z.copy(), v=z.copy(), u_prev=z.copy(), noise_rng=[None] * n_legs, faults=[None] * n_legs,
            k=np.zeros(n_legs, dtype=np.int64), zf=np.zeros((order, n_legs, n_sensors)),
            fresh=np.ones(n_legs, dtype=bool), mask=np.zeros((n_legs, n_sensors), dtype=bool),
        )  # fmt: skip

    def put(self, i: int, other: _ChainState) -> None:
        """Make leg ``i`` the (one-leg) state ``other``."""
        self.e[i], self.v[i], self.u_prev[i] = other.e[0], other.v[0], other.u_prev[0]
        self.noise_rng[i], self.faults[i] = other.noise_rng[0], other.faults[0]
        self.k[i], self.fresh[i] = 0, True
        self.mask = self.mask.copy()  # never overwrite a mask handed out before
        self.mask[i] = False


@dataclass(frozen=True, eq=False)
class _Chains:
    """The constants of L legs' sensor chains, stacked on a leading leg axis (the delay blocks per K)."""

    arrays: tuple[SensorArray, ...]
    b_quad: np.ndarray  # (L, S)
    r_baseline: np.ndarray  # (L, S)
    blocks: dict[int, tuple[list, list]] = dataclasses.field(default_factory=dict)

    @classmethod
    def of(cls, arrays: Sequence[SensorArray]) -> _Chains:
        return cls(
            tuple(arrays),
            np.stack([a.coefficients.b_quad for a in arrays]),
            np.stack([a.coefficients.r_baseline for a in arrays]),
        )

    def block(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Each leg's own :class:`BlockDelay`, stacked and split for the hot loop of :func:`_advance`.

        Returns:
            ``psi`` as [[p00, p01], [p10, p11]], each (L, S), and ``gains`` (2, K + 1, L, S): the gains
            of the K + 1 strains on the delayed strain and on its rate.
        """
        if k not in self.blocks:
            own = [a._block(k) for a in self.arrays]
            psi = np.stack([b.psi for b in own], axis=2)
            gains = np.ascontiguousarray(np.stack([b.gains for b in own], axis=2).transpose(1, 0, 2, 3))
            self.blocks[k] = ([[psi[0, 0], psi[0, 1]], [psi[1, 0], psi[1, 1]]], gains)
        return self.blocks[k]


def _advance(
    chains: _Chains, state: _ChainState, rows: slice | np.ndarray, lengths: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Run ``n`` sample intervals of some legs: (L, n, K, M) lengths -> (L, n, S) raw and mask.

    ``rows`` picks the legs' rows of ``state`` and ``chains`` (``slice(None)``: all of them, without
    copies), and those rows of ``state`` are updated. Each leg's arithmetic is elementwise over its
    own coefficients, so a leg gets the same numbers in a batch as alone; its faults and noise
    stream are its own. Samples of all legs are stacked as rows (leg after leg): numpy's cost per
    call grows with the number of axes, and this runs at every 10 Hz step.
    """
    first = chains.arrays[0]
    nl, n, k, _ = lengths.shape
    p, mos = first.params, first._mos
    check_lengths(lengths[0] if nl == 1 else lengths, first.l_min, p, "lengths", first.muscles)
    legs = range(nl) if isinstance(rows, slice) else rows.tolist()
    t = (state.k[rows][:, None] + 1 + np.arange(n)) / p.sample_rate  # (L, n)
    faulty = _faulty(state.faults, legs, t, p.dt)

    # Sensor length → strain at the fine instants; length faults act on the sensor length.
    ls = sensor_length(lengths.reshape(nl * n, k, -1), first.l_min, p)
    eps = strain(ls, p)[..., mos]  # (L * n, K, S)
    for j, f in faulty:
        if f.has_stage("length"):
            lj = ls[j * n : (j + 1) * n][..., mos].reshape(n * k, -1)
            t_fine = (t[j][:, None] - (k - 1 - np.arange(k)) * (p.dt / k)).reshape(-1)
            f.apply("length", lj, t_fine)
            eps[j * n : (j + 1) * n] = strain(lj, p).reshape(n, k, -1)
    eps_d = _delay(chains, state, rows, eps, nl)

    # Resistance; parameter faults act on b_quad and the baseline.
    b_quad, r_base = chains.b_quad[rows], chains.r_baseline[rows]
    own = [(j, f) for j, f in faulty if f.has_stage("params")]
    if own:
        # Every leg's coefficients at its rows, each faulty leg's changed in place in its own rows
        # (np.repeat: the copies np.broadcast_to(...).copy() made, at a third of the cost).
        coeffs = ResistanceParams(np.repeat(b_quad, n, 0), np.repeat(r_base, n, 0))
        for j, f in own:
            sl = slice(j * n, (j + 1) * n)
            f.apply("params", ResistanceParams(coeffs.b_quad[sl], coeffs.r_baseline[sl]), t[j])
        r = resistance(eps_d, coeffs.b_quad, coeffs.r_baseline)
    else:
        rep = n > 1 and nl > 1  # per-leg coefficients against the (L * n) rows
        r = resistance(eps_d, np.repeat(b_quad, n, 0) if rep else b_quad, np.repeat(r_base, n, 0) if rep else r_base)

    # Noise: one draw per sensor and sample for every sensor, so faults never shift others' noise.
    z = np.empty(r.shape)
    for j, i in enumerate(legs):
        state.noise_rng[i].standard_normal(out=z[j * n : (j + 1) * n])
    raw = r + p.noise * r * z
    for j, f in faulty:
        if f.has_stage("reading"):
            f.apply("reading", raw[j * n : (j + 1) * n], t[j])
    mask = np.zeros(raw.shape, dtype=bool)
    for j, f in faulty:
        f.mask(t[j], mask[j * n : (j + 1) * n])
    state.k[rows] += n
    return raw.reshape(nl, n, -1), mask.reshape(nl, n, -1)


def _faulty(faults: list[FaultState | None], legs: Sequence[int], t: np.ndarray, dt: float) -> list:
    """``(j, fault state)`` of the legs ``legs[j]`` whose faults may act in this block of samples ``t[j]``.

    A leg whose events are all before or after the block (from its first fine instant, within ``dt``
    before its first sample, to its last sample) does nothing there, so it is left out: in a stream of
    many legs this saves each one's calls at every sample before an onset.
    """
    out = [(j, f) for j, i in enumerate(legs) if (f := faults[i]) is not None]
    if not out:
        return out
    lo, hi = (t[:, 0] - dt).tolist(), t[:, -1].tolist()
    return [(j, f) for j, f in out if f.may_act(lo[j], hi[j])]


def _delay(chains: _Chains, state: _ChainState, rows: slice | np.ndarray, eps: np.ndarray, nl: int) -> np.ndarray:
    """The second-order delay of L legs' strains (L * n, K, S), one block map per sample: (L * n, S)."""
    k = eps.shape[1]
    n = eps.shape[0] // nl
    psi, gains = chains.block(k)
    if not isinstance(rows, slice):
        psi, gains = [[x[rows] for x in row] for row in psi], gains[:, :, rows]
    if n > 1 and nl > 1:
        gains = np.repeat(gains, n, axis=2)
    last = eps[:, -1].reshape(nl, n, -1)
    u_first = np.concatenate([state.u_prev[rows][:, None], last[:, :-1]], axis=1).reshape(1, nl * n, -1)
    if n == 1:  # streaming: one reduction instead of 2K small products (numpy's cost is per call)
        strains = np.concatenate([u_first, eps.transpose(1, 0, 2)])  # (K + 1, L, S)
        # A sum along a leading axis is added in order: the same numbers as the loop below.
        w_e, w_v = np.add.reduce(gains * strains, axis=1)
    else:  # long blocks: the loop keeps the temporaries small
        w_e, w_v = gains[0, 0] * u_first[0], gains[1, 0] * u_first[0]
        for i in range(1, k + 1):
            w_e += gains[0, i] * eps[:, i - 1]
            w_v += gains[1, i] * eps[:, i - 1]
    # Step the samples in order, all legs' sensors side by side as one flat (L * S) vector (1-D rows
    # keep numpy's per-call cost down over long blocks).
    (p00, p01), (p10, p11) = ([x.reshape(-1) for x in row] for row in psi)
    e, v = state.e[rows].reshape(-1), state.v[rows].reshape(-1)
    w_e, w_v = (w.reshape(nl, n, -1).transpose(1, 0, 2).reshape(n, -1) for w in (w_e, w_v))
    eps_d = np.empty(w_e.shape)
    for r in range(n):
        e, v = p00 * e + p01 * v + w_e[r], p10 * e + p11 * v + w_v[r]
        eps_d[r] = e
    e, v = e.reshape(nl, -1), v.reshape(nl, -1)
    if isinstance(rows, slice):
        state.e, state.v, state.u_prev = e, v, last[:, -1].copy()
    else:
        state.e[rows], state.v[rows], state.u_prev[rows] = e, v, last[:, -1]
    return eps_d.reshape(n, nl, -1).transpose(1, 0, 2).reshape(nl * n, -1)


class SensorArray:
    """The sensors of one leg: drawn once from the seed, run either streaming or over a whole array.

    Streaming (``reset`` then ``step`` per 0.1 s interval) and batch (``simulate``) run the same code on
    blocks of different size and give the same numbers; both build a fresh noise stream and fault state,
    so ``reset`` followed by T steps equals ``simulate`` over those T intervals. Several legs' arrays
    step together as a :class:`SensorBatch`, through the same code.

    Args:
        muscles: Muscle names, in the plant's muscle order.
        counts: Sensors on each muscle (the sensors of one muscle are contiguous, in muscle order).
        l_min: (M,) each muscle's shortest length over the range of motion, m.
        seed: The leg's seed (non-negative int); fixes the sensors' parameters and the noise stream.
        params: The sensor model's numbers.
    """

    def __init__(
        self,
        muscles: Sequence[str],
        counts: Sequence[int],
        l_min: Sequence[float] | np.ndarray,
        seed: int,
        params: SensorParams | None = None,
    ) -> None:
        self.muscles, self.counts = check_counts(muscles, counts)
        self.params = SensorParams() if params is None else params
        self.seed = _check_seed(seed)
        l_min = np.asarray(l_min, dtype=float)
        if l_min.shape != (self.n_muscles,):
            raise SensorError(f"l_min has shape {l_min.shape}, expected ({self.n_muscles},) (one per muscle)")
        if not np.isfinite(l_min).all():
            raise SensorError("l_min contains NaN or infinite values")
        self.l_min = l_min
        self.coefficients = draw_coefficients(self.n_sensors, self.seed, self.params)
        self._mos = np.repeat(np.arange(self.n_muscles), self.counts)
        self._b, self._a = lowpass(self.params)
        self._zi = scipy.signal.lfilter_zi(self._b, self._a)
        self._blocks: dict[int, BlockDelay] = {}
        self._chains = _Chains.of([self])
        self._state: _ChainState | None = None

    @property
    def n_muscles(self) -> int:
        return len(self.muscles)

    @property
    def n_sensors(self) -> int:
        return int(sum(self.counts))

    @property
    def faults(self) -> FaultState | None:
        """The live fault state of the streaming run (chosen sensors, per-event draws), or None."""
        return None if self._state is None else self._state.faults[0]

    @property
    def fault_mask(self) -> np.ndarray:
        """(S,) bool: which sensors were under a fault at the last ``step``."""
        if self._state is None or self._state.fresh[0]:
            raise SensorError("no step taken yet; call reset() and step() first")
        return self._state.mask[0]

    # ----------------------------------------------------------------------------------- streaming
    def reset(
        self,
        lengths0: Sequence[float] | np.ndarray,
        schedule: FaultSource | None = None,
        fault_seed: int | np.random.Generator | None = None,
        noise_seed: int | None = None,
    ) -> None:
        """Start a streaming run with the delay at rest at the strain of ``lengths0`` (time 0).

        Args:
            lengths0: (M,) muscle lengths at time 0, m.
            schedule: Faults to switch on during the run (times in s from this reset), or None.
            fault_seed: Seed of the fault draws (which sensors, per-sensor factors); needed with a schedule.
            noise_seed: Optional extra seed for the noise stream (for example the episode or trial), so
                runs of the same leg get fresh noise; None gives the leg's default noise stream.
        """
        self._state = self._start(lengths0, schedule, fault_seed, noise_seed)

    def step(self, lengths_block: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance one sample interval.

        Args:
            lengths_block: (K, M) muscle lengths at the K fine instants of the interval (the last one is
                the sample instant), m.

        Returns:
            ``(raw, filtered)``, each (S,) in kOhm, at the end of the interval. The fault mask of this
            sample is :attr:`fault_mask`.
        """
        if self._state is None:
            raise SensorError("call reset(lengths0) before step()")
        block = np.asarray(lengths_block, dtype=float)
        if block.ndim != 2 or block.shape[1] != self.n_muscles or block.shape[0] < 1:
            raise SensorError(
                f"lengths_block has shape {block.shape}, expected (K, {self.n_muscles}) (K fine instants by muscles)"
            )
        raw, out = _stream_step(self._chains, self._state, _ONE, block[None])
        return raw[0], out[0]

    def healthy_twin(self) -> SensorArray:
        """A copy of this streaming run that goes on without faults: the same state and noise stream.

        Stepped with the same lengths, the twin reads what the sensors would read had no fault ever
        started from now on (the noise is drawn per sensor and sample whatever the faults do). Closed-loop
        training data uses it: the motion of a faulted loop, labelled with healthy readings.

        Raises:
            SensorError: before ``reset``, or while a fault acts (the state already carries it).
        """
        if self._state is None:
            raise SensorError("call reset(lengths0) before healthy_twin()")
        if self._state.mask.any():
            raise SensorError("a fault acts on this run already; take the healthy twin before its onset")
        twin = copy.deepcopy(self)
        twin._state.faults[0] = None
        return twin

    # --------------------------------------------------------------------------------------- batch
    def simulate(
        self,
        lengths_fine: np.ndarray,
        lengths0: Sequence[float] | np.ndarray | None = None,
        schedule: FaultSource | None = None,
        fault_seed: int | np.random.Generator | None = None,
        noise_seed: int | None = None,
    ) -> SensorOutput:
        """Run the whole chain over a recording's fine lengths; the same numbers as streaming.

        Does not touch the streaming state.

        Args:
            lengths_fine: (T, K, M) muscle lengths at K fine instants per sample interval, m.
            lengths0: (M,) lengths at time 0; default ``lengths_fine[0, 0]`` (the first known lengths).
            schedule: Faults, or None for healthy sensors.
            fault_seed: Seed of the fault draws; needed with a schedule.
            noise_seed: Optional extra noise seed (see :meth:`reset`).

        Returns:
            Raw and filtered readings, the fault mask and the fault state that ran.
        """
        lengths_fine = np.asarray(lengths_fine, dtype=float)
        m = self.n_muscles
        if lengths_fine.ndim != 3 or lengths_fine.shape[2] != m or 0 in lengths_fine.shape[:2]:
            raise SensorError(f"lengths_fine has shape {lengths_fine.shape}, expected (T, K, {m}) with T, K >= 1")
        if lengths0 is None:
            lengths0 = lengths_fine[0, 0]
        state = self._start(lengths0, schedule, fault_seed, noise_seed)
        n = lengths_fine.shape[0]
        raw = np.empty((n, self.n_sensors))
        mask = np.empty((n, self.n_sensors), dtype=bool)
        for lo in range(0, n, _CHUNK):
            r, mk = _advance(self._chains, state, _ONE, lengths_fine[None, lo : lo + _CHUNK])
            raw[lo : lo + _CHUNK], mask[lo : lo + _CHUNK] = r[0], mk[0]
        readings = filter_readings(raw, self.params)
        return SensorOutput(raw=raw, readings=readings, fault_mask=mask, faults=state.faults[0])

    # ------------------------------------------------------------------------------------ internal
    def _start(
        self,
        lengths0: Sequence[float] | np.ndarray,
        schedule: FaultSource | None,
        fault_seed: int | np.random.Generator | None,
        noise_seed: int | None,
    ) -> _ChainState:
        """A fresh one-leg state: the delay at rest at the strain of ``lengths0``."""
        lengths0 = np.asarray(lengths0, dtype=float)
        if lengths0.shape != (self.n_muscles,):
            raise SensorError(f"lengths0 has shape {lengths0.shape}, expected ({self.n_muscles},)")
        check_lengths(lengths0, self.l_min, self.params, "lengths0", self.muscles)
        faults = None
        if schedule is not None:
            if fault_seed is None:
                raise SensorError("a fault schedule needs fault_seed (which sensors fail is a random draw)")
            faults = schedule.start(self.n_sensors, fault_seed)
        entropy = [self.seed, _NOISE_TAG] + ([] if noise_seed is None else [_check_seed(noise_seed, "noise_seed")])
        ls0 = sensor_length(lengths0, self.l_min, self.params)[self._mos][None]
        if faults is not None and faults.has_stage("length"):
            faults.apply("length", ls0, np.zeros(1))
        eps0 = strain(ls0[0], self.params)
        state = _ChainState.empty(1, self.n_sensors, len(self._b) - 1)
        state.e[0], state.u_prev[0] = eps0, eps0
        state.noise_rng[0], state.faults[0] = np.random.default_rng(entropy), faults
        return state

    def _block(self, k: int) -> BlockDelay:
        if k not in self._blocks:
            h = self.params.dt / k
            self._blocks[k] = lift_delay(discretize_delay(self.coefficients.zeta, self.coefficients.omega_n, h), k)
        return self._blocks[k]


_ONE = slice(None)  # the rows of a one-leg state: all of them


def _stream_step(
    chains: _Chains, state: _ChainState, rows: slice | np.ndarray, lengths: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One sample interval of the legs ``rows`` ((L, K, M) lengths): (L, S) raw and filtered readings."""
    raw, mask = _advance(chains, state, rows, lengths[:, None])
    raw = raw[:, 0]
    first = chains.arrays[0]
    b, a = first._b, first._a
    z = state.zf[:, rows]
    fresh = state.fresh[rows]
    if fresh.any():  # the filter starts at the steady state of a leg's first raw sample
        z[:, fresh] = first._zi[:, None, None] * raw[fresh]
    out = b[0] * raw + z[0]
    for i in range(len(z) - 1):
        z[i] = b[i + 1] * raw + z[i + 1] - a[i + 1] * out
    z[-1] = b[-1] * raw - a[-1] * out
    if not isinstance(rows, slice):
        state.zf[:, rows] = z
    state.fresh[rows] = False
    # A new mask array each step: masks handed out earlier (``fault_mask``) are never overwritten.
    if isinstance(rows, slice):
        state.mask = mask[:, 0]
    else:
        state.mask = state.mask.copy()
        state.mask[rows] = mask[:, 0]
    return raw, out


class SensorBatch:
    """The sensor arrays of n legs stepped as one; each leg's readings are those of its own array, bit for bit.

    The chain's arithmetic runs once over all legs (every stage is elementwise over each leg's own
    coefficients); the fault state and the noise stream stay per leg, as in :class:`SensorArray`.
    Legs are reset one by one (each with its own schedule and seeds) and may be stepped in any subset.

    Args:
        arrays: One :class:`SensorArray` per leg, with the same muscles, counts, parameters and ``l_min``.
    """

    def __init__(self, arrays: Sequence[SensorArray]) -> None:
        arrays = tuple(arrays)
        if not arrays:
            raise SensorError("a SensorBatch needs at least one SensorArray")
        first = arrays[0]
        for i, a in enumerate(arrays):
            same = (a.muscles, a.counts, a.params) == (first.muscles, first.counts, first.params)
            if not (same and np.array_equal(a.l_min, first.l_min)):
                raise SensorError(
                    f"sensor array {i} differs from array 0 in muscles, counts, params or l_min; a batch shares them"
                )
        self.arrays = arrays
        self._chains = _Chains.of(arrays)
        self._state = _ChainState.empty(len(arrays), first.n_sensors, len(first._b) - 1)
        self._ready = np.zeros(len(arrays), dtype=bool)

    @classmethod
    def for_seeds(
        cls,
        muscles: Sequence[str],
        counts: Sequence[int],
        l_min: Sequence[float] | np.ndarray,
        seeds: Sequence[int],
        params: SensorParams | None = None,
    ) -> SensorBatch:
        """One array per leg seed (the same seed is the same physical sensors as ``SensorArray(..., seed)``)."""
        return cls([SensorArray(muscles, counts, l_min, s, params) for s in seeds])

    @property
    def n(self) -> int:
        return len(self.arrays)

    @property
    def muscles(self) -> tuple[str, ...]:
        return self.arrays[0].muscles

    @property
    def counts(self) -> tuple[int, ...]:
        return self.arrays[0].counts

    @property
    def n_muscles(self) -> int:
        return self.arrays[0].n_muscles

    @property
    def n_sensors(self) -> int:
        return self.arrays[0].n_sensors

    @property
    def faults(self) -> list[FaultState | None]:
        """Each leg's live fault state, or None."""
        return list(self._state.faults)

    @property
    def fault_mask(self) -> np.ndarray:
        """(n, S) bool: which sensors were under a fault at each leg's last step (False before the first)."""
        return self._state.mask

    def _index(self, index: Any) -> np.ndarray:
        if index is None:
            return np.arange(self.n)
        idx = np.asarray(index)
        if idx.dtype == bool:
            if idx.shape != (self.n,):
                raise SensorError(f"a leg mask must have shape ({self.n},), got {idx.shape}")
            return np.flatnonzero(idx)
        idx = idx.reshape(-1)
        if idx.size and (not np.issubdtype(idx.dtype, np.integer) or idx.min() < 0 or idx.max() >= self.n):
            raise SensorError(f"leg indices must be ints in [0, {self.n}), got {index!r}")
        if np.unique(idx).size != idx.size:
            raise SensorError(f"leg indices repeat: {idx.tolist()}")
        return idx.astype(np.int64)

    def reset(
        self,
        index: Any,
        lengths0: np.ndarray,
        schedules: Sequence[FaultSource | None] | None = None,
        fault_seeds: Sequence[Any] | None = None,
        noise_seeds: Sequence[int | None] | None = None,
    ) -> None:
        """Start a streaming run for some legs, each as :meth:`SensorArray.reset` would.

        Args:
            index: Which legs (None for all; see :meth:`step`).
            lengths0: (k, M) muscle lengths at time 0 of the k reset legs.
            schedules: None, or one schedule (or None) per reset leg.
            fault_seeds: None, or one fault seed per reset leg (needed where a schedule is given).
            noise_seeds: None, or one noise seed (or None) per reset leg.
        """
        idx = self._index(index)
        lengths0 = np.asarray(lengths0, dtype=float)
        if lengths0.shape != (idx.size, self.n_muscles):
            raise SensorError(f"lengths0 has shape {lengths0.shape}, expected ({idx.size}, {self.n_muscles})")
        per_leg = {"schedules": schedules, "fault_seeds": fault_seeds, "noise_seeds": noise_seeds}
        for name, values in per_leg.items():
            if values is not None and len(values) != idx.size:
                raise SensorError(f"{name} has {len(values)} entries for {idx.size} reset legs")
        for j, i in enumerate(idx):
            pick = [None if v is None else v[j] for v in per_leg.values()]
            self._state.put(i, self.arrays[i]._start(lengths0[j], *pick))
            self._ready[i] = True

    def step(self, lengths_block: np.ndarray, index: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Advance one sample interval of some legs (default all).

        Args:
            lengths_block: (k, K, M) muscle lengths of the k stepped legs at the K fine instants.
            index: None (all legs in order), a leg index, distinct indices or an (n,) bool mask.

        Returns:
            ``(raw, filtered)``, each (k, S) in kOhm; the fault masks are :attr:`fault_mask`.
        """
        idx = self._index(index)
        if not self._ready[idx].all():
            raise SensorError(f"leg(s) {idx[~self._ready[idx]].tolist()} were never reset; call reset() first")
        block = np.asarray(lengths_block, dtype=float)
        m = self.n_muscles
        if block.ndim != 3 or block.shape[0] != idx.size or block.shape[2] != m or block.shape[1] < 1:
            raise SensorError(
                f"lengths_block has shape {block.shape}, expected ({idx.size}, K, {m}) "
                "(legs by fine instants by muscles)"
            )
        rows = slice(None) if index is None else idx
        return _stream_step(self._chains, self._state, rows, block)


# ------------------------------------------------------------------------------------- recordings
def _floats(values: Any, name: str) -> tuple[float, ...]:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if not np.isfinite(arr).all():
        raise SensorError(f"SensorConfig.{name} contains NaN or infinite values")
    return tuple(float(x) for x in arr)


@dataclass(frozen=True)
class SensorConfig:
    """Everything that fixes the sensor readings of one leg over one recording (``meta["sensors"]``).

    Attributes:
        seed: The leg's seed: the sensors' drawn parameters and their default noise stream.
        counts: Sensors on each muscle, in the muscle order of the plant.
        l_min: (M,) each muscle's shortest length over the range of motion, m.
        lengths0: (M,) muscle lengths at time 0, where the delay starts at rest; None: the first fine
            lengths of the recording.
        noise_seed: Extra seed of the noise stream (for example the trial or episode), or None.
        params: The sensor model's numbers.
    """

    seed: int
    counts: tuple[int, ...]
    l_min: tuple[float, ...]
    lengths0: tuple[float, ...] | None = None
    noise_seed: int | None = None
    params: SensorParams = SensorParams()

    def __post_init__(self) -> None:
        object.__setattr__(self, "seed", _check_seed(self.seed))
        if self.noise_seed is not None:
            object.__setattr__(self, "noise_seed", _check_seed(self.noise_seed, "noise_seed"))
        counts = tuple(self.counts)
        if not counts or any(isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 1 for c in counts):
            raise SensorError(f"SensorConfig.counts must be ints >= 1, one per muscle, got {self.counts!r}")
        object.__setattr__(self, "counts", tuple(int(c) for c in counts))
        object.__setattr__(self, "l_min", _floats(self.l_min, "l_min"))
        if len(self.l_min) != len(self.counts):
            raise SensorError(f"l_min has shape ({len(self.l_min)},), expected ({len(self.counts)},) (one per muscle)")
        if self.lengths0 is not None:
            object.__setattr__(self, "lengths0", _floats(self.lengths0, "lengths0"))
        if not isinstance(self.params, SensorParams):
            raise SensorError(f"SensorConfig.params must be a SensorParams, got {type(self.params).__name__}")

    @property
    def n_sensors(self) -> int:
        return int(sum(self.counts))

    def replace(self, **changes: Any) -> SensorConfig:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The JSON-serializable form stored in ``meta["sensors"]`` (read back by :meth:`from_dict`)."""
        return {
            "seed": self.seed,
            "noise_seed": self.noise_seed,
            "counts": list(self.counts),
            "l_min": list(self.l_min),
            "lengths0": None if self.lengths0 is None else list(self.lengths0),
            "params": dataclasses.asdict(self.params),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SensorConfig:
        """A configuration from :meth:`to_dict`'s form (``meta["sensors"]`` of any softleg recording)."""
        try:
            return cls(
                seed=data["seed"],
                counts=tuple(data["counts"]),
                l_min=tuple(data["l_min"]),
                lengths0=None if data.get("lengths0") is None else tuple(data["lengths0"]),
                noise_seed=data.get("noise_seed"),
                params=SensorParams(**data["params"]) if "params" in data else SensorParams(),
            )
        except (KeyError, TypeError) as exc:
            raise SensorError(f"not a sensor configuration ({type(exc).__name__}: {exc})") from None

    @classmethod
    def for_recording(
        cls,
        recording: Recording,
        seed: int | None = None,
        *,
        l_min: Sequence[float] | np.ndarray | None = None,
        counts: int | Sequence[int] | None = None,
        params: SensorParams | None = None,
        noise_seed: int | None = None,
    ) -> SensorConfig:
        """The sensors of a recording: explicit arguments first, then ``meta['sensors']``, then defaults.

        Defaults: ``l_min`` and ``lengths0`` from the recording's metadata (as :func:`testbed.collect.record`
        writes them), the model's sensors per muscle, :class:`SensorParams`.
        """
        stored = dict(recording.meta.get("sensors", {}))
        if seed is None:
            seed = stored.get("seed")
        if seed is None:
            raise SensorError("no sensor seed: pass seed (the leg's seed) or use a recording made by add_sensors")
        if l_min is None:
            l_min = stored.get("l_min", recording.meta.get("l_min"))
        if l_min is None:
            raise SensorError(
                "no l_min: pass l_min (each muscle's shortest length over the range of motion) or store it in "
                "recording.meta['l_min']"
            )
        if counts is None:
            counts = stored.get("counts", recording.sensor_counts)
        if counts is None:
            counts = load_model(recording.model).sensor_counts
        if isinstance(counts, (int, np.integer)):
            counts = (int(counts),) * len(recording.muscles)
        if params is None:
            params = SensorParams(**stored["params"]) if "params" in stored else SensorParams()
        if noise_seed is None:
            noise_seed = stored.get("noise_seed")
        lengths0 = stored.get("lengths0", recording.meta.get("lengths0"))
        return cls(
            seed=seed,
            counts=tuple(counts),
            l_min=l_min,
            lengths0=lengths0,
            noise_seed=noise_seed,
            params=params,
        )

    def array(self, muscles: Sequence[str]) -> SensorArray:
        """The :class:`SensorArray` these settings describe, on the plant's ``muscles``."""
        return SensorArray(muscles, self.counts, self.l_min, self.seed, self.params)

    def simulate(
        self, recording: Recording, schedule: FaultSource | None = None, fault_seed: Any = None
    ) -> SensorOutput:
        """Run these sensors (and the faults of ``schedule``) over a recording's fine muscle lengths."""
        if abs(recording.dt - self.params.dt) > 1e-9:
            raise SensorError(f"recording dt is {recording.dt} s but the sensors sample every {self.params.dt} s")
        return self.array(recording.muscles).simulate(
            recording.lengths_fine,
            self.lengths0,
            schedule=schedule,
            fault_seed=fault_seed,
            noise_seed=self.noise_seed,
        )


def sense_recording(
    recording: Recording,
    config: SensorConfig,
    schedule: FaultSource | None = None,
    fault_seed: int | np.random.Generator | None = None,
) -> Recording:
    """Fill a recording's sensor columns by running ``config`` (and the faults of ``schedule``) over it.

    The one place a recording gets its readings: :func:`add_sensors`, :func:`testbed.faults.apply_faults`
    and :meth:`testbed.sensed.SensedLeg.simulate` all come here.

    Returns:
        The recording with ``raw``, ``readings``, ``fault_mask`` and ``sensor_counts``;
        ``meta['sensors']`` is ``config.to_dict()``, and ``meta['faults']`` describes the schedule, its
        seed and the chosen sensors (removed for a healthy run).
    """
    out = config.simulate(recording, schedule=schedule, fault_seed=fault_seed)
    meta = {**recording.meta, "sensors": config.to_dict()}
    if schedule is None:
        meta.pop("faults", None)
    else:
        meta["faults"] = {
            "seed": int(fault_seed) if isinstance(fault_seed, (int, np.integer)) else None,
            "schedule": schedule.to_dict(),
            "events": out.faults.to_dict(),
        }
    return recording.replace(
        raw=out.raw,
        readings=out.readings,
        fault_mask=out.fault_mask,
        sensor_counts=config.counts,
        meta=meta,
    )


def add_sensors(
    recording: Recording,
    seed: int,
    *,
    l_min: Sequence[float] | np.ndarray | None = None,
    counts: int | Sequence[int] | None = None,
    params: SensorParams | None = None,
    noise_seed: int | None = None,
) -> Recording:
    """Add healthy sensor readings to a plant recording.

    Args:
        recording: A recording with ``lengths_fine`` (T, K, M).
        seed: The leg's seed (the same seed is the same set of sensors).
        l_min: (M,) shortest muscle lengths; default ``recording.meta['l_min']``.
        counts: Sensors per muscle (an int for all, or one per muscle); default by model (10, 20 for rflb).
        params: Sensor model numbers; default :class:`SensorParams`.
        noise_seed: Optional extra noise seed (for example the trial), so trials of one leg get fresh noise.

    Returns:
        The recording with ``raw``, ``readings``, ``fault_mask`` (all False) and ``sensor_counts`` filled,
        and ``meta['sensors']`` holding everything needed to recompute it (as
        :func:`testbed.faults.apply_faults` does; :meth:`SensorConfig.from_dict` reads it). The delay
        starts at rest at ``meta['lengths0']`` if present, else at ``lengths_fine[0, 0]``.
    """
    config = SensorConfig.for_recording(
        recording, seed, l_min=l_min, counts=counts, params=params, noise_seed=noise_seed
    )
    return sense_recording(recording, config)
