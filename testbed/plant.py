"""The musculoskeletal leg: PyBullet rigid bodies moved by Hill-type muscles acting as tendon forces.

Every 1 ms physics step, each muscle's length and lengthening velocity are read off its path geometry
(:mod:`testbed.geometry`), its tension follows the Hill model (:mod:`testbed.muscles`), and the
tensions are applied as the joint torques ``tau_i = sum_j r_ji * F_j`` given by the path's moment arms
(the equivalent of pulling the bodies along the path). PyBullet's default joint motors are disabled
and the URDF joint limits are enforced by PyBullet's joint-limit constraints.

:meth:`Leg.hold` fixes the distal segment (the tibia: the foot) to the world where it is, the way a
hand or a fixture would hold the foot while the muscles keep pulling (paper §4.2): a PyBullet
``JOINT_FIXED`` constraint between the tibia link and the world frame at the tibia's current pose.
The constraint is solved with the contacts and joint limits inside ``stepSimulation``, so the 1 kHz
kernel does not change; the muscles still read their lengths from the (now fixed) joint angles and
still apply their torques, which the constraint absorbs. :meth:`Leg.release` removes it.

:meth:`Leg.apply_load` makes the world push the leg instead of stopping it: an external torque on each
joint (a weight carried, a hand or a wall pushing the foot), held until changed, added to the muscles'
joint torques at every 1 ms step inside the kernel.

One :class:`Leg` owns one PyBullet client, so several legs in one process never share a world.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from testbed.kernel import build_kernel, reference_kernel
from testbed.models import ModelSpec, load_model
from testbed.muscles import muscle_force

PHYSICS_DT = 0.001
SAMPLE_DT = 0.1
N_SUBSTEPS = round(SAMPLE_DT / PHYSICS_DT)
FINE_STEPS = 10  # muscle-length samples per 10 Hz interval handed to the sensors (100 Hz)
HOLD_MAX_FORCE = 1e5  # [N] cap of the holding constraint: far above what the muscles can pull


class Leg:
    """One musculoskeletal leg in its own PyBullet world.

    Args:
        model: Model name (``original``, ``rflb``, ``six_muscle``) or a loaded :class:`ModelSpec`.
        gui: Open the PyBullet GUI instead of the headless DIRECT client.
        gravity: Gravitational acceleration [m/s^2] along -z.
        kernel: ``"compiled"`` (default) runs the model-specialised inner loop of
            :mod:`testbed.kernel`; ``"reference"`` the plain numpy loop it is tested against.

    Excitations ``u`` passed to :meth:`step` are clipped to [0, 1] (a muscle's drive saturates);
    NaN or infinite entries and a wrong length raise ``ValueError``.
    """

    def __init__(
        self,
        model: str | ModelSpec = "original",
        *,
        gui: bool = False,
        gravity: float = 9.81,
        kernel: str = "compiled",
    ):
        if kernel not in ("compiled", "reference"):
            raise ValueError(f"unknown kernel {kernel!r}; valid: compiled, reference")
        self.spec = model if isinstance(model, ModelSpec) else load_model(model)
        self._client = p.connect(p.GUI if gui else p.DIRECT)
        if self._client < 0:
            raise RuntimeError("could not start a PyBullet client")
        cid = self._client
        p.setGravity(0.0, 0.0, -gravity, physicsClientId=cid)
        p.setTimeStep(PHYSICS_DT, physicsClientId=cid)
        self._body = p.loadURDF(str(self.spec.urdf), useFixedBase=True, physicsClientId=cid)
        names = [
            p.getJointInfo(self._body, k, physicsClientId=cid)[1].decode()
            for k in range(p.getNumJoints(self._body, physicsClientId=cid))
        ]
        self._joint_ids = [names.index(j.name) for j in self.spec.joints]
        for k in range(-1, len(names)):
            p.changeDynamics(
                self._body, k, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0, physicsClientId=cid
            )
        # Disable the default velocity motors so that only the muscles move the joints.
        p.setJointMotorControlArray(
            self._body,
            self._joint_ids,
            p.VELOCITY_CONTROL,
            forces=[0.0] * len(self._joint_ids),
            physicsClientId=cid,
        )
        build = reference_kernel if kernel == "reference" else build_kernel
        self._kernel = build(self.spec, N_SUBSTEPS, N_SUBSTEPS // FINE_STEPS)
        self._n_muscles = self.spec.muscles.n_muscles
        self.time = 0.0
        self._u = np.zeros(self._n_muscles)
        self._a = [0.0] * self._n_muscles
        self.lengths_fine = np.zeros((FINE_STEPS, self._n_muscles))
        self._hold: int | None = None
        self._load = [0.0] * len(self._joint_ids)
        self.reset()

    # ----------------------------------------------------------------------------------- lifecycle
    @property
    def model(self) -> str:
        return self.spec.name

    @property
    def n_muscles(self) -> int:
        return self._n_muscles

    @property
    def n_joints(self) -> int:
        return len(self._joint_ids)

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        if self._client is not None and self._client >= 0:
            try:
                p.disconnect(physicsClientId=self._client)
            except p.error:
                pass
            self._client = -1

    def __enter__(self) -> Leg:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    def reset(self, seed: int | None = None, angles: np.ndarray | None = None) -> None:
        """Put the leg at rest with all activations zero.

        Args:
            seed: Without ``angles``, a seed draws the starting posture uniformly within the middle 80 %
                of each joint's range; with neither, the leg starts at the reference posture.
            angles: (J,) starting joint angles [rad], within the joint limits.
        """
        limits = self.spec.limits
        if angles is not None:
            q0 = np.asarray(angles, dtype=float).reshape(-1)
            if q0.shape != (self.n_joints,):
                raise ValueError(f"angles must have shape ({self.n_joints},), got {np.shape(angles)}")
            if not np.all(np.isfinite(q0)):
                raise ValueError("angles must be finite")
            if np.any(q0 < limits[:, 0] - 1e-9) or np.any(q0 > limits[:, 1] + 1e-9):
                raise ValueError(f"angles {np.degrees(q0).round(2)} deg lie outside the joint limits")
        elif seed is not None:
            rng = np.random.default_rng(seed)
            span = limits[:, 1] - limits[:, 0]
            q0 = rng.uniform(limits[:, 0] + 0.1 * span, limits[:, 1] - 0.1 * span)
        else:
            q0 = self.spec.reference_posture.copy()
        self.release()
        self.apply_load(0.0)
        for jid, q in zip(self._joint_ids, q0, strict=True):
            p.resetJointState(self._body, jid, float(q), 0.0, physicsClientId=self._client)
        self.time = 0.0
        self._u = np.zeros(self._n_muscles)
        self._a = [0.0] * self._n_muscles
        self.lengths_fine = np.repeat(self.muscle_lengths()[None], FINE_STEPS, axis=0)

    # ----------------------------------------------------------------------------------------- hold
    @property
    def held(self) -> bool:
        """True while :meth:`hold` fixes the foot."""
        return self._hold is not None

    def hold(self, max_force: float = HOLD_MAX_FORCE) -> None:
        """Fix the tibia (and with it the foot and every joint) to the world at its current pose.

        The joint velocities are set to zero at the same instant (the fixture stops the foot), so
        the constraint does not have to absorb an impact. The muscles keep acting; their torques
        go into the constraint, whose force is capped at ``max_force`` [N]. Holding a held leg does
        nothing; :meth:`release` (or :meth:`reset`) lets go.
        """
        if self._hold is not None:
            return
        cid = self._client
        link = self._joint_ids[-1]  # the distal segment: the chain's last joint moves the tibia
        for jid, q in zip(self._joint_ids, self.joint_angles(), strict=True):
            p.resetJointState(self._body, jid, float(q), 0.0, physicsClientId=cid)
        # Constraint frames are relative to a link's centre of mass, so the world-side frame is the
        # tibia's centre-of-mass pose now (getLinkState's linkWorldPosition/Orientation).
        state = p.getLinkState(self._body, link, computeForwardKinematics=True, physicsClientId=cid)
        self._hold = p.createConstraint(
            self._body, link, -1, -1, p.JOINT_FIXED, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], state[0],
            [0.0, 0.0, 0.0, 1.0], state[1], physicsClientId=cid,
        )  # fmt: skip
        p.changeConstraint(self._hold, maxForce=float(max_force), physicsClientId=cid)

    def release(self) -> None:
        """Let go of a held foot (idempotent)."""
        if self._hold is not None:
            p.removeConstraint(self._hold, physicsClientId=self._client)
            self._hold = None

    # ----------------------------------------------------------------------------------------- load
    @property
    def load(self) -> np.ndarray:
        """(J,) the external joint torques [N m] the world applies now (zeros: none)."""
        return np.array(self._load)

    def apply_load(self, torque: float | np.ndarray) -> None:
        """Apply an external torque to the joints from the next step on, until changed (0 removes it).

        Args:
            torque: [N m], positive drives the joint angle up (flexes the knee, as the moment arms'
                sign). A number loads the knee (the last joint) alone; a (J,) array loads every joint.

        Raises:
            ValueError: For a wrong length or a non-finite torque.
        """
        arr = np.asarray(torque, dtype=float)
        if arr.ndim == 0:
            arr = np.zeros(self.n_joints) + np.eye(self.n_joints)[-1] * float(arr)
        if arr.shape != (self.n_joints,):
            raise ValueError(
                f"a load is one torque (the knee) or one per joint ({self.n_joints}: "
                f"{', '.join(self.spec.joint_names)}); got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"load torques must be finite, got {arr}")
        self._load = [float(x) for x in arr]

    # ---------------------------------------------------------------------------------------- step
    def step(self, u: np.ndarray) -> None:
        """Hold excitations ``u`` (M,) for one 10 Hz sample (100 physics steps of 1 ms).

        Afterwards :attr:`lengths_fine` holds the muscle lengths at the 10 evenly spaced instants of the
        interval (100 Hz; the last is the current length), which the sensors integrate.
        """
        u = self.check_excitation(u)
        self._u = u
        spec = self.spec.muscles
        # Exact first-order activation for a held excitation: rising or falling for the whole sample.
        alpha = [
            math.exp(-PHYSICS_DT / (spec.tau_act if ui > ai else spec.tau_deact))
            for ui, ai in zip(u.tolist(), self._a, strict=True)
        ]
        ext = self._load if any(self._load) else None
        self._a = self._kernel(
            self._body, self._client, self._joint_ids, u.tolist(), alpha, self._a, self.lengths_fine, ext
        )
        self.time += SAMPLE_DT

    def check_excitation(self, u: np.ndarray) -> np.ndarray:
        """Validate and clip an excitation vector (see the class docstring)."""
        arr = np.asarray(u, dtype=float)
        if arr.shape != (self._n_muscles,):
            raise ValueError(
                f"u must have shape ({self._n_muscles},) for the {self.model} model's muscles "
                f"{', '.join(self.spec.muscle_names)}; got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"u must be finite, got {arr}")
        return np.clip(arr, 0.0, 1.0)

    def render_rgb(self, width: int = 320, height: int = 320) -> np.ndarray:
        """An (height, width, 3) uint8 side view of the leg (PyBullet's software renderer)."""
        cid = self._client
        target = [0.0, 0.0, -0.42] if len(self._joint_ids) == 1 else [0.0, 0.0, -0.35]
        view = p.computeViewMatrixFromYawPitchRoll(target, 1.6, 0.0, 0.0, 0.0, 2, physicsClientId=cid)
        proj = p.computeProjectionMatrixFOV(45.0, width / height, 0.05, 5.0, physicsClientId=cid)
        _, _, rgba, _, _ = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=cid)
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3]

    # ------------------------------------------------------------------------------------- getters
    def joint_angles(self) -> np.ndarray:
        """(J,) joint angles [rad], in the model's joint order."""
        states = p.getJointStates(self._body, self._joint_ids, physicsClientId=self._client)
        return np.array([s[0] for s in states])

    def joint_velocities(self) -> np.ndarray:
        """(J,) joint angular velocities [rad/s]."""
        states = p.getJointStates(self._body, self._joint_ids, physicsClientId=self._client)
        return np.array([s[1] for s in states])

    def knee_angle(self) -> float:
        """Knee angle [rad]: 0 straight, positive flexed."""
        return float(self.joint_angles()[self.spec.joint_names.index("knee")])

    def muscle_lengths(self) -> np.ndarray:
        """(M,) muscle-tendon path lengths [m]."""
        return self.spec.muscle_lengths(self.joint_angles())

    def moment_arms(self) -> np.ndarray:
        """(M, J) moment arms [m]; positive drives the joint angle up."""
        return self.spec.moment_arms(self.joint_angles())

    def muscle_velocities(self) -> np.ndarray:
        """(M,) lengthening velocities [m/s]."""
        return -self.moment_arms() @ self.joint_velocities()

    def activations(self) -> np.ndarray:
        """(M,) current activations in [0, 1]."""
        return np.array(self._a)

    def excitations(self) -> np.ndarray:
        """(M,) excitations held during the last sample."""
        return self._u.copy()

    def muscle_forces(self) -> np.ndarray:
        """(M,) tendon tensions [N] in the current state."""
        return muscle_force(self.muscle_lengths(), self.muscle_velocities(), self.activations(), self.spec.muscles)

    def joint_torques(self) -> np.ndarray:
        """(J,) joint torques [N m] the muscles apply in the current state."""
        return self.muscle_forces() @ self.moment_arms()
