"""PID control of the leg's joints from the tracking env's observation.

Per tracked joint, a PID on the *estimated* angle (the observation's estimate, never the true angle
unless the env runs in oracle mode): derivative on measurement (no kick when the target steps),
clamping anti-windup (the integrator holds while the output is saturated in the error's direction).
The command ``c_j`` of each joint is mapped to muscle excitations with a co-contraction level:
``u_m = clip(co + sum_j W_mj c_j, 0, 1)``, where ``W_mj`` is the sign of muscle m's moment arm about
joint j at the reference posture (agonists up, antagonists down, muscles not crossing j untouched).

Gains are tuned per model and stored in ``policies/pid_gains.toml``. The controller has the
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


@dataclass(frozen=True)
class PIDGains:
    """Gains per tracked joint, in the observation's units (angles over half the joint range).

    Attributes:
        kp: (J,) proportional gains (excitation per half-range of error).
        ki: (J,) integral gains (per half-range second).
        kd: (J,) derivative gains on the measurement (per half-range per second).
        co_contraction: Baseline excitation of every muscle, in [0, 1).
    """

    kp: tuple[float, ...]
    ki: tuple[float, ...]
    kd: tuple[float, ...]
    co_contraction: float

    def __post_init__(self) -> None:
        if not len(self.kp) == len(self.ki) == len(self.kd):
            raise ValueError("kp, ki and kd need one entry per tracked joint")
        if not 0.0 <= self.co_contraction < 1.0:
            raise ValueError(f"co_contraction must lie in [0, 1), got {self.co_contraction}")
        if any(g < 0 for g in (*self.kp, *self.ki, *self.kd)):
            raise ValueError("PID gains must be non-negative")


def load_gains(model: str, path: str | Path = GAINS_FILE) -> PIDGains:
    """The stored gains of ``model``."""
    check_model_name(model)
    table = tomllib.loads(Path(path).read_text())
    if model not in table:
        raise ValueError(f"{path}: no PID gains for model {model!r}")
    g = table[model]
    return PIDGains(tuple(g["kp"]), tuple(g["ki"]), tuple(g["kd"]), float(g["co_contraction"]))


def muscle_map(model: str) -> np.ndarray:
    """(M, J) signs of each muscle's moment arm about each joint at the reference posture."""
    spec = load_model(model)
    arms = spec.moment_arms(spec.reference_posture)
    return np.sign(np.where(np.abs(arms) > 1e-6, arms, 0.0))


class PIDController:
    """PID per joint on the estimated angle, mapped to agonist/antagonist excitations.

    Args:
        model: Leg model (sets the muscle map and, by default, the gains).
        gains: Gains; default the model's stored gains.
        dt: Control period [s].
    """

    def __init__(self, model: str, gains: PIDGains | None = None, dt: float = SAMPLE_DT):
        self.model = model
        self.gains = gains or load_gains(model)
        self.W = muscle_map(model)
        self.n_muscles, self.n_joints = self.W.shape
        if len(self.gains.kp) != self.n_joints:
            raise ValueError(f"{model} tracks {self.n_joints} joint(s); gains have {len(self.gains.kp)}")
        self.dt = dt
        self._kp, self._ki, self._kd = (np.asarray(g, float) for g in (self.gains.kp, self.gains.ki, self.gains.kd))
        self._limit = max(self.gains.co_contraction, 1.0 - self.gains.co_contraction)
        self.reset()

    def reset(self) -> None:
        self._integral = np.zeros(self.n_joints)

    def command(self, target: np.ndarray, estimate: np.ndarray, estimate_rate: np.ndarray) -> np.ndarray:
        """Joint commands c (J,) from target and estimate (half-range units) and the estimate's rate."""
        error = target - estimate
        raw = self._kp * error + self._ki * self._integral - self._kd * estimate_rate
        # Clamping anti-windup: integrate unless saturated with the error pushing further into it.
        grow = (np.abs(raw) < self._limit) | (np.sign(error) != np.sign(raw))
        self._integral = self._integral + np.where(grow, error * self.dt, 0.0)
        out = self._kp * error + self._ki * self._integral - self._kd * estimate_rate
        return np.clip(out, -self._limit, self._limit)

    def excitations(self, command: np.ndarray) -> np.ndarray:
        """Muscle excitations (M,) in [0, 1] for joint commands (J,)."""
        return np.clip(self.gains.co_contraction + self.W @ command, 0.0, 1.0)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Excitations for one observation of the tracking env."""
        J = self.n_joints
        obs = np.asarray(obs, dtype=float)
        target, estimate, change = obs[:J], obs[J : 2 * J], obs[2 * J : 3 * J]
        return self.excitations(self.command(target, estimate, change / self.dt)).astype(np.float32)

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """stable-baselines3-style: ``(action, state)`` for one observation or a batch."""
        obs = np.asarray(obs)
        if obs.ndim == 1:
            return self.act(obs), state
        return np.stack([self.act(o) for o in obs]), state
