"""Hill-type muscle model (paper eq. 4) as pure functions of arrays plus a frozen parameter dataclass.

    F = F_CE(l^, v^, a) + F_spring(l^) + F_damper(v^),   l^ = l / l_ref,  v^ = v / v_ref

- active contractile element ``F_CE = a * F_MAX * f_l(l^) * f_v(v^)`` with a Gaussian force-length
  curve ``f_l = exp(-((l^ - 1) / w)^2)`` and a sigmoid force-velocity curve
  ``f_v = N / (1 + (N - 1) * exp(-k * v^))`` (v positive when lengthening): 1 when isometric, close to 0
  when shortening at v_ref, saturating at N (the eccentric force enhancement) when lengthening fast;
- passive spring only when stretched past resting length: ``F_MAX * k_pe * (l^ - 1)^2`` for ``l^ > 1``;
- linear damper ``F_MAX * d * v^``.

The sum is a tendon tension, so it is clipped at zero: a tendon pulls, it never pushes.

Activation follows the excitation with first-order dynamics, faster when rising than when falling
(``tau_act`` < ``tau_deact``; the paper's slowest muscle time constant is 1.2 s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MuscleParams:
    """Parameters of M muscles; every array field has shape (M,).

    Attributes:
        names: Muscle names.
        f_max: Maximum isometric force F_MAX [N] (paper Table 1).
        l_ref: Resting (optimal) length l_ref [m] (Table 1).
        v_ref: Maximum contraction velocity v_ref [m/s] (Table 1).
        fl_width: Width w of the Gaussian force-length curve (in units of l_ref).
        fv_eccentric: Eccentric force-velocity plateau N (> 1).
        fv_slope: Steepness k of the force-velocity sigmoid.
        passive_stiffness: k_pe, passive force over F_MAX per squared normalized stretch.
        damping: d, damper force over F_MAX per unit normalized velocity.
        tau_act: Activation time constant when the excitation exceeds the activation [s].
        tau_deact: Deactivation time constant [s].
    """

    names: tuple[str, ...]
    f_max: np.ndarray
    l_ref: np.ndarray
    v_ref: np.ndarray
    fl_width: np.ndarray
    fv_eccentric: np.ndarray
    fv_slope: np.ndarray
    passive_stiffness: np.ndarray
    damping: np.ndarray
    tau_act: float
    tau_deact: float

    @property
    def n_muscles(self) -> int:
        return len(self.names)


def force_length(l_hat: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Active force-length factor: a Gaussian of the normalized length, 1 at l^ = 1."""
    x = (l_hat - 1.0) / width
    return np.exp(-x * x)


def force_velocity(v_hat: np.ndarray, eccentric: np.ndarray, slope: np.ndarray) -> np.ndarray:
    """Force-velocity factor: a logistic sigmoid of the normalized lengthening velocity, 1 at v^ = 0."""
    return eccentric / (1.0 + (eccentric - 1.0) * np.exp(-slope * v_hat))


def passive_force(l_hat: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
    """Passive spring over F_MAX: quadratic in the stretch past resting length, zero below it."""
    stretch = np.maximum(l_hat - 1.0, 0.0)
    return stiffness * stretch * stretch


def muscle_force(length: np.ndarray, velocity: np.ndarray, activation: np.ndarray, p: MuscleParams) -> np.ndarray:
    """Tendon tension [N] of each muscle (eq. 4), clipped at zero.

    Args:
        length: (..., M) muscle lengths [m].
        velocity: (..., M) lengthening velocities [m/s].
        activation: (..., M) activations in [0, 1].
        p: Muscle parameters.
    """
    l_hat = length / p.l_ref
    v_hat = velocity / p.v_ref
    active = activation * force_length(l_hat, p.fl_width) * force_velocity(v_hat, p.fv_eccentric, p.fv_slope)
    total = p.f_max * (active + passive_force(l_hat, p.passive_stiffness) + p.damping * v_hat)
    return np.maximum(total, 0.0)


def activation_step(
    activation: np.ndarray, excitation: np.ndarray, dt: float, tau_act: float, tau_deact: float
) -> np.ndarray:
    """Exact solution of ``da/dt = (u - a) / tau`` over ``dt`` for an excitation held constant.

    With u held, a moves monotonically toward u, so the time constant (rise or fall) is fixed for the
    whole interval and the exponential is exact for any ``dt``.
    """
    tau = np.where(excitation > activation, tau_act, tau_deact)
    return excitation + (activation - excitation) * np.exp(-dt / tau)
