"""PID control of the leg's joints from the tracking env's observation.

Per tracked joint, a PID on the *estimated* angle (the observation's estimate, never the true angle
unless the env runs in oracle mode): derivative on measurement (no kick when the target steps), with
an optional first-order filter, and clamping anti-windup (the integrator holds while the output is
saturated in the error's direction). The command ``c_j`` of each joint is mapped to muscle
excitations with a co-contraction level: ``u_m = clip(co + sum_j W_mj c_j, 0, 1)``, where ``W_mj`` is
the sign of muscle m's moment arm about joint j at the reference posture (agonists up, antagonists
down, muscles not crossing j untouched).

Optionally (one-joint models), a feedforward from the target replaces the fixed co-contraction: the
excitation pattern that holds each angle, measured from the plant (:func:`measure_feedforward`), is
read at the target plus ``feedforward_lead`` seconds of its current rate (the leg near the middle of
its range is slow, a first-order lag of about a second, so the pattern of where the target is going
is the one to apply now). The feedback then only corrects what the pattern misses and can be gentle,
which is what the estimated-angle loop needs: the estimate resonates near 0.65 Hz (gain about 3,
phase -90 deg against the true angle), so a stiff loop through it oscillates.

Gains are tuned per model and per feedback source (``estimate`` or ``oracle``) and stored in
``policies/pid_gains.toml`` (written by ``python benchmarks/tune_pid.py``). The controller has the
stable-baselines3 ``predict`` signature, so evaluation code treats it like a trained policy.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from testbed.models import check_model_name, load_model
from testbed.plant import SAMPLE_DT

GAINS_FILE = Path(str(resources.files("policies"))) / "pid_gains.toml"
SOURCES = ("estimate", "oracle")


@dataclass(frozen=True)
class Feedforward:
    """The excitation pattern that holds each angle of a one-joint leg.

    Attributes:
        angles_deg: (N,) increasing joint angles [deg].
        excitations: (N, M) excitations in [0, 1] that hold the leg at each angle.
    """

    angles_deg: tuple[float, ...]
    excitations: tuple[tuple[float, ...], ...]

    def __post_init__(self) -> None:
        a, u = np.asarray(self.angles_deg, float), np.asarray(self.excitations, float)
        if a.ndim != 1 or len(a) < 2 or np.any(np.diff(a) <= 0):
            raise ValueError("feedforward angles_deg must be at least two increasing angles")
        if u.shape[0] != len(a) or u.ndim != 2:
            raise ValueError(f"feedforward excitations must have one row per angle ({len(a)}), got {u.shape}")
        if np.any(~np.isfinite(u)) or np.any(u < 0.0) or np.any(u > 1.0):
            raise ValueError("feedforward excitations must lie in [0, 1]")
        object.__setattr__(self, "_table", (a, u))  # arrays once, not per control step

    def __call__(self, angle_rad: float) -> np.ndarray:
        """Excitations (M,) for a target angle, linearly interpolated, held past the table's ends."""
        a, u = self._table
        x = min(max(float(np.degrees(angle_rad)), a[0]), a[-1])
        k = min(int(np.searchsorted(a, x, side="right")) - 1, len(a) - 2)
        w = (x - a[k]) / (a[k + 1] - a[k])
        return u[k] * (1.0 - w) + u[k + 1] * w


@dataclass(frozen=True)
class PIDGains:
    """Gains per tracked joint, in the observation's units (angles over half the joint range).

    Attributes:
        kp: (J,) proportional gains (excitation per half-range of error).
        ki: (J,) integral gains (per half-range second).
        kd: (J,) derivative gains on the measurement (per half-range per second).
        co_contraction: Baseline excitation of every muscle, in [0, 1) (ignored with a feedforward,
            whose patterns hold their own co-contraction).
        derivative_tau: Time constant [s] of the first-order filter on the derivative (0: none).
        feedforward: Excitation pattern per target angle, or None (fixed co-contraction).
        feedforward_lead: Read the feedforward this many seconds ahead along the target's rate.
    """

    kp: tuple[float, ...]
    ki: tuple[float, ...]
    kd: tuple[float, ...]
    co_contraction: float
    derivative_tau: float = 0.0
    feedforward: Feedforward | None = None
    feedforward_lead: float = 0.0

    def __post_init__(self) -> None:
        if not len(self.kp) == len(self.ki) == len(self.kd):
            raise ValueError("kp, ki and kd need one entry per tracked joint")
        if not 0.0 <= self.co_contraction < 1.0:
            raise ValueError(f"co_contraction must lie in [0, 1), got {self.co_contraction}")
        if any(g < 0 for g in (*self.kp, *self.ki, *self.kd)):
            raise ValueError("PID gains must be non-negative")
        if self.derivative_tau < 0 or self.feedforward_lead < 0:
            raise ValueError("derivative_tau and feedforward_lead must be non-negative")


def load_gains(model: str, source: str = "estimate", path: str | Path = GAINS_FILE) -> PIDGains:
    """The stored gains of ``model`` for a feedback ``source`` (``estimate`` or ``oracle``).

    A model's table holds the shared keys; an optional ``[<model>.<source>]`` sub-table overrides
    them for that source, and its ``feedforward`` sub-table (``angles_deg``, ``excitations``) adds
    the feedforward.
    """
    check_model_name(model)
    if source not in SOURCES:
        raise ValueError(f"unknown feedback source {source!r}; valid: {', '.join(SOURCES)}")
    table = tomllib.loads(Path(path).read_text())
    if model not in table:
        raise ValueError(f"{path}: no PID gains for model {model!r}")
    g = {k: v for k, v in table[model].items() if not isinstance(v, dict)}
    g.update(table[model].get(source, {}))
    ff = g.pop("feedforward", None)
    try:
        if ff is not None:
            ff = Feedforward(tuple(ff["angles_deg"]), tuple(map(tuple, ff["excitations"])))
        return PIDGains(
            tuple(float(x) for x in g["kp"]),
            tuple(float(x) for x in g["ki"]),
            tuple(float(x) for x in g["kd"]),
            float(g["co_contraction"]),
            derivative_tau=float(g.get("derivative_tau", 0.0)),
            feedforward=ff,
            feedforward_lead=float(g.get("feedforward_lead", 0.0)),
        )
    except KeyError as exc:
        raise ValueError(f"{path}: [{model}] ({source}) lacks {exc.args[0]!r}") from None


def muscle_map(model: str) -> np.ndarray:
    """(M, J) signs of each muscle's moment arm about each joint at the reference posture."""
    spec = load_model(model)
    arms = spec.moment_arms(spec.reference_posture)
    return np.sign(np.where(np.abs(arms) > 1e-6, arms, 0.0))


class PIDController:
    """PID per joint on the estimated angle, mapped to agonist/antagonist excitations.

    Args:
        model: Leg model (sets the muscle map and, by default, the gains).
        gains: Gains; default the model's stored gains for ``source``.
        dt: Control period [s].
        source: Feedback the stored gains were tuned for: ``estimate`` or ``oracle``.
    """

    def __init__(self, model: str, gains: PIDGains | None = None, dt: float = SAMPLE_DT, source: str = "estimate"):
        self.model = model
        self.gains = gains or load_gains(model, source)
        self.W = muscle_map(model)
        self.n_muscles, self.n_joints = self.W.shape
        if len(self.gains.kp) != self.n_joints:
            raise ValueError(f"{model} tracks {self.n_joints} joint(s); gains have {len(self.gains.kp)}")
        ff = self.gains.feedforward
        if ff is not None and (self.n_joints != 1 or len(ff.excitations[0]) != self.n_muscles):
            raise ValueError(f"a feedforward needs a one-joint model and {self.n_muscles} excitations per angle")
        limits = load_model(model).limits
        self._mid, self._half = limits.mean(axis=1), (limits[:, 1] - limits[:, 0]) / 2
        self._lo, self._hi = limits[:, 0], limits[:, 1]
        self.dt = dt
        self._kp, self._ki, self._kd = (np.asarray(g, float) for g in (self.gains.kp, self.gains.ki, self.gains.kd))
        self._limit = max(self.gains.co_contraction, 1.0 - self.gains.co_contraction)
        self._alpha = dt / (self.gains.derivative_tau + dt)
        self.reset()

    def reset(self) -> None:
        self._integral = np.zeros(self.n_joints)
        self._rate = None
        self._prev_target = None

    def command(self, target: np.ndarray, estimate: np.ndarray, estimate_rate: np.ndarray) -> np.ndarray:
        """Feedback commands c (J,) from target and estimate (half-range units) and the estimate's rate."""
        rate = np.asarray(estimate_rate, float)
        self._rate = rate if self._rate is None else self._rate + self._alpha * (rate - self._rate)
        error = target - estimate
        raw = self._kp * error + self._ki * self._integral - self._kd * self._rate
        # Clamping anti-windup: integrate unless saturated with the error pushing further into it.
        grow = (np.abs(raw) < self._limit) | (np.sign(error) != np.sign(raw))
        self._integral = self._integral + np.where(grow, error * self.dt, 0.0)
        out = self._kp * error + self._ki * self._integral - self._kd * self._rate
        return np.clip(out, -self._limit, self._limit)

    def baseline(self, target: np.ndarray) -> np.ndarray:
        """Excitations (M,) before feedback: the feedforward pattern, or the co-contraction."""
        ff = self.gains.feedforward
        if ff is None:
            return np.full(self.n_muscles, self.gains.co_contraction)
        rate = np.zeros_like(target) if self._prev_target is None else (target - self._prev_target) / self.dt
        self._prev_target = target.copy()
        ahead = self._mid + self._half * (target + self.gains.feedforward_lead * rate)
        return ff(float(np.clip(ahead, self._lo, self._hi)[0]))

    def excitations(self, command: np.ndarray, baseline: np.ndarray | None = None) -> np.ndarray:
        """Muscle excitations (M,) in [0, 1] for joint commands (J,) on top of a baseline."""
        base = self.gains.co_contraction if baseline is None else baseline
        return np.clip(base + self.W @ command, 0.0, 1.0)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Excitations for one observation of the tracking env."""
        J = self.n_joints
        obs = np.asarray(obs, dtype=float)
        target, estimate, change = obs[:J], obs[J : 2 * J], obs[2 * J : 3 * J]
        baseline = self.baseline(target)
        return self.excitations(self.command(target, estimate, change / self.dt), baseline).astype(np.float32)

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """stable-baselines3-style: ``(action, state)`` for one observation or a batch."""
        obs = np.asarray(obs)
        if obs.ndim == 1:
            return self.act(obs), state
        return np.stack([self.act(o) for o in obs]), state


def measure_feedforward(
    model: str,
    angles_deg: np.ndarray,
    co_contraction: float,
    *,
    settle_seconds: float = 5.0,
    seed: int = 0,
    iterations: int = 14,
) -> Feedforward:
    """The excitation pattern ``clip(co + W c, 0, 1)`` that holds each angle, from the plant itself.

    For each angle, bisects the joint command c in ``[-limit, limit]`` (``limit = max(co, 1 - co)``,
    the PID's own range) so that the leg, started at that angle and held ``settle_seconds`` at the
    pattern, settles there: the settled angle grows with c (flexors up, extensors down) and does not
    depend on where the leg starts. Angles the leg cannot hold get the nearest pattern it can.
    """
    from testbed.plant import Leg

    W = muscle_map(model)
    if W.shape[1] != 1:
        raise ValueError(f"a feedforward table needs a one-joint model; {model} has {W.shape[1]} joints")
    w = W[:, 0]
    limit = max(co_contraction, 1.0 - co_contraction)
    steps = int(round(settle_seconds / SAMPLE_DT))
    rows = []
    with Leg(model) as leg:

        def settled(c: float, start: float) -> float:
            leg.reset(seed=seed, angles=np.radians([start]))
            u = np.clip(co_contraction + w * c, 0.0, 1.0)
            for _ in range(steps):
                leg.step(u)
            return float(np.degrees(leg.joint_angles()[0]))

        for angle in np.asarray(angles_deg, float):
            lo, hi = -limit, limit
            for _ in range(iterations):
                mid = (lo + hi) / 2
                if settled(mid, angle) < angle:
                    lo = mid
                else:
                    hi = mid
            rows.append(tuple(float(x) for x in np.clip(co_contraction + w * (lo + hi) / 2, 0.0, 1.0)))
    return Feedforward(tuple(float(a) for a in angles_deg), tuple(rows))
