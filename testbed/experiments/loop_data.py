"""Training data from the closed loop (issue 11): the motion a controller makes, with true labels.

Babbling (ramps and holds over seconds) hardly moves the leg at the 0.3-1 Hz where the sensors'
second-order delay distorts the readings most, and where a PID loop lives. Two sources here cover it,
both healthy, both through the tracking env's public API (so the sensors, their noise and the leg are
the ones the estimator meets in the loop), each episode seeded from :data:`testbed.splits.TRAIN_EPISODES`:

- :func:`excited_loop_episode`: a PID on the **true** angle tracks a random target kind with randomly
  scaled gains, and a random **multisine** (components log-spaced over ``band`` Hz, phases random) is
  added to its joint command: broadband motion over the whole range, independent of any estimator;
- :func:`estimator_loop_episode`: the PID runs on an **estimator's output** (DAgger): the motion that
  estimator's own errors make the loop do, labelled with the true angle. Retraining on it and
  collecting again is the DAgger iteration.

A third source is for the proprioception net alone: :func:`kinematic_episode` moves the joints along a
synthetic trajectory (slow waypoints plus a random multisine up to 2 Hz) through the model's muscle
geometry and the leg's sensor chain, without the plant. The sensors only see muscle lengths, so these
readings are what the sensors would give for that motion, however the leg came to make it; the leg
itself (slow muscles, a first-order lag of about a second) can hardly be driven above 0.5 Hz by any
excitation, yet a loop through an estimate that over-reads there oscillates there. The excitations of
these episodes are zeros: they must never train the LSTM, which models the plant.

Each returns a :class:`testbed.experiments.training.Episode` (u, readings, angles).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from testbed.envs import TARGET_KINDS, KneeTrackingEnv
from testbed.experiments.evaluation import PAPER_FAULTS
from testbed.faults import FaultSchedule
from testbed.models import load_model
from testbed.plant import FINE_STEPS, SAMPLE_DT
from testbed.splits import TRAIN_EPISODES, check_selection


@dataclass(frozen=True)
class Excitation:
    """The multisine added to the PID's joint command in :func:`excited_loop_episode`.

    Attributes:
        band: (low, high) frequencies [Hz] of the components (log-uniform).
        components: Number of sinusoids.
        amplitude: (low, high) range of the sum's peak amplitude, drawn per episode (command units:
            excitation per joint before the muscle map).
        gain_scale: (low, high) range of a random factor on the oracle gains kp, ki, kd.
        noise: Standard deviation of white noise added to each muscle's excitation.
        tilt: Each component's amplitude grows as ``frequency ** tilt`` (the leg attenuates fast
            commands, so a flat command spectrum hardly moves it above 0.5 Hz).
    """

    band: tuple[float, float] = (0.05, 1.5)
    components: int = 8
    amplitude: tuple[float, float] = (0.05, 0.35)
    gain_scale: tuple[float, float] = (0.15, 1.0)
    noise: float = 0.02
    tilt: float = 0.0

    def __post_init__(self) -> None:
        lo, hi = self.band
        if not 0 < lo <= hi < 0.5 / SAMPLE_DT:
            raise ValueError(f"excitation band must satisfy 0 < low <= high < {0.5 / SAMPLE_DT} Hz, got {self.band}")
        if self.components < 1 or not 0 <= self.amplitude[0] <= self.amplitude[1] or self.noise < 0:
            raise ValueError("excitation needs components >= 1, 0 <= amplitude low <= high and noise >= 0")
        if not 0 < self.gain_scale[0] <= self.gain_scale[1]:
            raise ValueError(f"gain_scale must satisfy 0 < low <= high, got {self.gain_scale}")


def multisine(n_steps: int, n_joints: int, rng: np.random.Generator, excitation: Excitation) -> np.ndarray:
    """(n_steps, n_joints) random multisine with peak amplitude drawn from ``excitation.amplitude``."""
    t = np.arange(n_steps) * SAMPLE_DT
    lo, hi = np.log(excitation.band[0]), np.log(excitation.band[1])
    out = np.empty((n_steps, n_joints))
    for j in range(n_joints):
        f = np.exp(rng.uniform(lo, hi, excitation.components))
        phase = rng.uniform(0, 2 * np.pi, excitation.components)
        weight = f**excitation.tilt
        x = (weight[None, :] * np.sin(2 * np.pi * f[None, :] * t[:, None] + phase[None, :])).sum(axis=1)
        peak = np.abs(x).max() if n_steps else 1.0
        out[:, j] = x / max(peak, 1e-9) * rng.uniform(*excitation.amplitude)
    return out


def _rollout(
    env: KneeTrackingEnv, seed: int, act: Callable[[np.ndarray, int], np.ndarray], healthy: bool = False
) -> Any:
    """One episode of ``act`` in ``env``; ``healthy`` records the readings of the sensors' healthy twin.

    With ``healthy`` the loop runs on the (possibly faulted) readings while the episode records what the
    same sensors would have read without faults (:meth:`testbed.sensors.SensorArray.healthy_twin`).
    """
    from testbed.experiments.training import Episode

    u, y, q = [], [], []
    try:
        obs, _ = env.reset(seed=int(seed))
        twin = env.sensed.sensors.healthy_twin() if healthy else None
        for k in range(env.episode_steps):
            a = np.clip(act(obs, k), 0.0, 1.0)
            obs, _, _, _, info = env.step(a)
            u.append(a)
            y.append(info["readings"] if twin is None else twin.step(env.leg.lengths_fine)[1])
            q.append(info["true_angles"])
    finally:
        env.close()
    return Episode(np.array(u), np.array(y), np.array(q))


def _check_seed(seed: int) -> int:
    if int(seed) not in range(TRAIN_EPISODES.seeds[0], TRAIN_EPISODES.seeds[-1] + 1):
        raise ValueError(
            f"training episodes take seeds from splits.TRAIN_EPISODES "
            f"({TRAIN_EPISODES.seeds[0]}-{TRAIN_EPISODES.seeds[-1]}), got {seed}"
        )
    check_selection(episodes=[seed], what="loop training data")
    return int(seed)


def excited_loop_episode(
    model: str, seed: int, *, seconds: float = 30.0, leg_seed: int = 0, excitation: Excitation | None = None
) -> Any:
    """A PID on the true angle (oracle gains, randomly scaled) tracking a random target kind, with a
    random multisine added to its command (see the module docstring). Seeded by ``seed`` alone."""
    from policies.pid import PIDController, PIDGains, load_gains

    seed = _check_seed(seed)
    excitation = excitation or Excitation()
    rng = np.random.default_rng([seed, 0x4558])  # "EX"
    base = load_gains(model, "oracle")
    scale = rng.uniform(*excitation.gain_scale)
    gains = PIDGains(
        tuple(scale * k for k in base.kp),
        tuple(scale * k for k in base.ki),
        tuple(scale * k for k in base.kd),
        base.co_contraction,
        derivative_tau=base.derivative_tau,
    )
    target = TARGET_KINDS[int(rng.integers(len(TARGET_KINDS)))]
    env = KneeTrackingEnv(model, None, target=target, episode_seconds=seconds, leg_seed=leg_seed)
    pid = PIDController(model, gains)
    drive = multisine(env.episode_steps, pid.n_joints, rng, excitation)
    noise = rng.normal(0.0, excitation.noise, (env.episode_steps, pid.n_muscles))
    J = pid.n_joints

    def act(obs: np.ndarray, k: int) -> np.ndarray:
        target_, estimate, change = obs[:J], obs[J : 2 * J], obs[2 * J : 3 * J]
        command = pid.command(target_, estimate, change / pid.dt) + drive[k]
        return pid.excitations(command, pid.baseline(target_)) + noise[k]

    return _rollout(env, seed, act)


def estimator_loop_episode(
    model: str,
    estimator: Any,
    gains: Any,
    seed: int,
    *,
    target: str | None = None,
    seconds: float = 30.0,
    leg_seed: int = 0,
    faults: FaultSchedule | None = None,
) -> Any:
    """The PID with ``gains`` on ``estimator``'s output (a DAgger episode), labelled with the true angle.

    ``target`` None draws the target kind from the seed. With ``faults`` (times from the episode's
    start) the loop runs on the faulted readings, the estimator's detection and all, and the episode
    records the healthy twin's readings: the motion a faulted loop makes, with the readings both nets
    must learn (the LSTM predicts healthy readings; the TDFNN's masks stand in for what detection
    removes). The episode's targets, start and noise are those of the same seed without faults.
    """
    from policies.pid import PIDController

    seed = _check_seed(seed)
    if target is None:
        target = TARGET_KINDS[int(np.random.default_rng([seed, 0x4441]).integers(len(TARGET_KINDS)))]
    env = KneeTrackingEnv(model, estimator, target=target, episode_seconds=seconds, leg_seed=leg_seed, faults=faults)
    pid = PIDController(model, gains)
    return _rollout(env, seed, lambda obs, _k: pid.act(obs), healthy=faults is not None)


def dagger_fault(seed: int, seconds: float = 30.0, fraction: float = 0.3) -> FaultSchedule:
    """The fault of a faulted DAgger episode: one of the paper's four on ``fraction`` of the sensors.

    Drawn from ``seed`` alone (its own stream, so the episode's other draws stay those of the healthy
    episode): the type uniformly among Lost, Stretch, Offset and Deviation, the onset uniform over the
    middle half of the episode.
    """
    rng = np.random.default_rng([_check_seed(seed), 0x4446])  # "DF"
    fault = PAPER_FAULTS[int(rng.integers(len(PAPER_FAULTS)))]
    onset = float(rng.uniform(0.25, 0.75) * seconds)
    return FaultSchedule([(onset, fault, fraction)])


def loop_seeds(first: int, n: int) -> Sequence[int]:
    """``n`` training episode seeds starting ``first`` seeds into :data:`TRAIN_EPISODES`."""
    return TRAIN_EPISODES.seeds[first : first + n]


@dataclass(frozen=True)
class Kinematics:
    """The synthetic joint trajectories of :func:`kinematic_episode`.

    Attributes:
        band: (low, high) frequencies [Hz] of the multisine components (log-uniform).
        components: (low, high) range of the number of sinusoids per joint, drawn per episode (a single
            sinusoid about a slowly moving posture is what a ringing loop looks like; many make broadband
            motion).
        amplitude_deg: (low, high) range of the multisine's peak amplitude [deg], drawn per episode.
        hold: (low, high) seconds between the slow trajectory's waypoints (cosine transitions).
        margin_deg: The waypoints stay this far from the joint's stops; the sum is clipped at the stops.
    """

    band: tuple[float, float] = (0.1, 2.0)
    components: tuple[int, int] = (1, 10)
    amplitude_deg: tuple[float, float] = (0.5, 15.0)
    hold: tuple[float, float] = (1.0, 8.0)
    margin_deg: float = 5.0

    def __post_init__(self) -> None:
        if not 0 < self.band[0] <= self.band[1] < 0.5 / SAMPLE_DT:
            raise ValueError(f"kinematic band must satisfy 0 < low <= high < {0.5 / SAMPLE_DT} Hz, got {self.band}")
        if not 1 <= self.components[0] <= self.components[1] or not 0 <= self.amplitude_deg[0] <= self.amplitude_deg[1]:
            raise ValueError("kinematics need 1 <= components low <= high and 0 <= amplitude low <= high")
        if not 0 < self.hold[0] <= self.hold[1] or self.margin_deg < 0:
            raise ValueError("kinematics need 0 < hold low <= high and margin_deg >= 0")


def _waypoints(t: np.ndarray, lo: float, hi: float, hold: tuple[float, float], rng: np.random.Generator) -> np.ndarray:
    knots_t, knots_v = [0.0], [rng.uniform(lo, hi)]
    while knots_t[-1] <= t[-1]:
        knots_t.append(knots_t[-1] + rng.uniform(*hold))
        knots_v.append(rng.uniform(lo, hi))
    kt, kv = np.asarray(knots_t), np.asarray(knots_v)
    k = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(kt) - 2)
    w = 0.5 - 0.5 * np.cos(np.pi * np.clip((t - kt[k]) / (kt[k + 1] - kt[k]), 0, 1))
    return kv[k] * (1 - w) + kv[k + 1] * w


def kinematic_trajectory(model: str, n_steps: int, rng: np.random.Generator, kinematics: Kinematics) -> np.ndarray:
    """(n_steps, FINE_STEPS, J) joint angles [rad] at the sensors' fine instants of each 0.1 s interval."""
    spec = load_model(model)
    h = SAMPLE_DT / FINE_STEPS
    t = np.arange(n_steps * FINE_STEPS + 1) * h  # instant 0 (the rest state) and every fine instant after
    margin = np.radians(kinematics.margin_deg)
    out = np.empty((len(t), len(spec.joints)))
    lo_f, hi_f = np.log(kinematics.band[0]), np.log(kinematics.band[1])
    for j, (lo, hi) in enumerate(spec.limits):
        base = _waypoints(t, lo + margin, hi - margin, kinematics.hold, rng)
        k = int(rng.integers(kinematics.components[0], kinematics.components[1] + 1))
        f = np.exp(rng.uniform(lo_f, hi_f, k))
        phase = rng.uniform(0, 2 * np.pi, k)
        x = np.sin(2 * np.pi * f[None, :] * t[:, None] + phase[None, :]).sum(axis=1)
        amp = np.radians(rng.uniform(*kinematics.amplitude_deg))
        out[:, j] = np.clip(base + amp * x / max(np.abs(x).max(), 1e-9), lo, hi)
    return out


def kinematic_episode(
    model: str, seed: int, *, seconds: float = 60.0, leg_seed: int = 0, kinematics: Kinematics | None = None
) -> Any:
    """The leg's sensors on a synthetic joint trajectory (see the module docstring); excitations are zeros."""
    from testbed.experiments.training import Episode
    from testbed.recording import Recording
    from testbed.sensors import add_sensors

    seed = _check_seed(seed)
    spec = load_model(model)
    n = int(round(seconds / SAMPLE_DT))
    q = kinematic_trajectory(model, n, np.random.default_rng([seed, 0x4B49]), kinematics or Kinematics())  # "KI"
    lengths_all = spec.muscle_lengths(q)  # (1 + n K, M)
    fine = lengths_all[1:].reshape(n, FINE_STEPS, -1)
    angles = q[FINE_STEPS::FINE_STEPS]
    lengths = fine[:, -1]
    rec = Recording(
        model=model,
        dt=SAMPLE_DT,
        muscles=spec.muscle_names,
        joints=spec.joint_names,
        time=(np.arange(n) + 1) * SAMPLE_DT,
        u=np.zeros((n, len(spec.muscle_names))),
        angles=angles,
        velocities=np.gradient(angles, SAMPLE_DT, axis=0),
        lengths=lengths,
        length_rates=np.gradient(lengths, SAMPLE_DT, axis=0),
        lengths_fine=fine,
        meta={
            "seed": seed,
            "l_min": spec.l_min.tolist(),
            "l_max": spec.l_max.tolist(),
            "lengths0": lengths_all[0].tolist(),
        },
    )
    rec = add_sensors(rec, leg_seed, noise_seed=seed)
    return Episode(rec.u, rec.readings, rec.angles)


def cached_episodes(path: Any, make: Callable[[], list]) -> list:
    """Episodes from ``path`` (an ``.npz`` written here) if it exists, else ``make()`` saved there atomically."""
    from pathlib import Path

    from testbed.experiments.training import Episode
    from testbed.io import atomic_save

    path = Path(path)
    if path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                n = int(z["n"])
                return [Episode(z[f"u_{i}"], z[f"readings_{i}"], z[f"angles_{i}"]) for i in range(n)]
        except (OSError, KeyError, ValueError):
            pass  # unreadable: make them again
    episodes = make()
    arrays = {f"{k}_{i}": getattr(e, k) for i, e in enumerate(episodes) for k in ("u", "readings", "angles")}
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_save(path, lambda fh: np.savez(fh, n=np.array(len(episodes)), **arrays))
    return episodes
