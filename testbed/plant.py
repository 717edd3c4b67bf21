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
:class:`LegBatch` steps many legs together, as branches of shared bodies where that leaves each
leg's numbers those of a leg alone (see there).
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as p

from testbed import kernel_jit
from testbed.kernel import build_kernel, reference_kernel
from testbed.models import ModelSpec, load_model
from testbed.muscles import muscle_force

PHYSICS_DT = 0.001
SAMPLE_DT = 0.1
N_SUBSTEPS = round(SAMPLE_DT / PHYSICS_DT)
FINE_STEPS = 10  # muscle-length samples per 10 Hz interval handed to the sensors (100 Hz)
HOLD_MAX_FORCE = 1e5  # [N] cap of the holding constraint: far above what the muscles can pull


def _connect(gui: bool, gravity: float) -> int:
    """A new PyBullet client with the plant's gravity and 1 ms time step."""
    cid = p.connect(p.GUI if gui else p.DIRECT)
    if cid < 0:
        raise RuntimeError("could not start a PyBullet client")
    p.setGravity(0.0, 0.0, -gravity, physicsClientId=cid)
    p.setTimeStep(PHYSICS_DT, physicsClientId=cid)
    return cid


def _joint_names(body: int, cid: int) -> list[str]:
    return [
        p.getJointInfo(body, k, physicsClientId=cid)[1].decode()
        for k in range(p.getNumJoints(body, physicsClientId=cid))
    ]


def _free_links(body: int, cid: int) -> None:
    """No damping of PyBullet's own on any link: the joints' damping is the model's, in the kernel."""
    for k in range(-1, p.getNumJoints(body, physicsClientId=cid)):
        p.changeDynamics(body, k, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0, physicsClientId=cid)


KERNELS = ("compiled", "jit", "generated", "reference")


def _kernel_builder(kernel: str) -> Callable[..., Callable[..., list]]:
    """The builder of a named inner loop; ``compiled`` is the fastest this install has (numba's when present)."""
    if kernel not in KERNELS:
        raise ValueError(f"unknown kernel {kernel!r}; valid: {', '.join(KERNELS)}")
    if kernel == "reference":
        return reference_kernel
    if kernel == "jit" or (kernel == "compiled" and kernel_jit.available()):
        return kernel_jit.build_jit_kernel
    return build_kernel


def _batch_only(*_args) -> list:
    raise RuntimeError("this leg shares its PyBullet body with other legs of a LegBatch; step the batch instead")


class Leg:
    """One musculoskeletal leg in its own PyBullet world.

    Args:
        model: Model name (``original``, ``rflb``, ``six_muscle``) or a loaded :class:`ModelSpec`.
        gui: Open the PyBullet GUI instead of the headless DIRECT client.
        gravity: Gravitational acceleration [m/s^2] along -z.
        kernel: ``"compiled"`` (default) runs the fastest inner loop this install has: ``"jit"``
            (:mod:`testbed.kernel_jit`, the muscles' arithmetic compiled by numba) where numba is
            installed, else ``"generated"`` (:mod:`testbed.kernel`, model-specialised straight-line
            Python). All three give the same numbers bit for bit; ``"reference"`` is the plain numpy
            loop they are tested against.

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
        build = _kernel_builder(kernel)
        spec = model if isinstance(model, ModelSpec) else load_model(model)
        cid = _connect(gui, gravity)
        self._client, self._owns_client = cid, True  # so that a failure below still disconnects
        body = p.loadURDF(str(spec.urdf), useFixedBase=True, physicsClientId=cid)
        names = _joint_names(body, cid)
        _free_links(body, cid)
        self._setup(spec, cid, body, [names.index(j.name) for j in spec.joints], build, owns_client=True)

    @classmethod
    def _in_body(cls, spec: ModelSpec, cid: int, body: int, joint_ids: list[int]) -> Leg:
        """A leg that is one branch of a body shared with other legs (see :class:`LegBatch`).

        It has no client of its own and no kernel: its batch steps the shared world.
        """
        leg = cls.__new__(cls)
        leg._setup(spec, cid, body, joint_ids, None, owns_client=False)
        return leg

    def _setup(self, spec: ModelSpec, cid: int, body: int, joint_ids: list[int], build, owns_client: bool) -> None:
        self.spec = spec
        self._client, self._body, self._joint_ids = cid, body, list(joint_ids)
        self._owns_client = owns_client
        # Disable the default velocity motors so that only the muscles move the joints.
        p.setJointMotorControlArray(
            body, self._joint_ids, p.VELOCITY_CONTROL, forces=[0.0] * len(self._joint_ids), physicsClientId=cid
        )
        self._kernel = _batch_only if build is None else build(spec, N_SUBSTEPS, N_SUBSTEPS // FINE_STEPS)
        self._n_muscles = spec.muscles.n_muscles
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
        """Disconnect the PyBullet client (idempotent; a leg of a :class:`LegBatch` leaves it to the batch)."""
        if self._client is not None and self._client >= 0:
            if self._owns_client:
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


# ------------------------------------------------------------------------------------------ batch
LEGS_PER_BODY = 8  # legs of a one-joint model per shared body: the fastest at 16-64 legs (bench_vec_env)
_MAX_LEGS_PER_BODY = 32  # PyBullet's joint-state request fails past 128 links (3 per leg here)


@dataclass(eq=False)
class _World:
    """One PyBullet client of a batch and the legs it steps: one leg alone, or several branches of a body."""

    client: int
    body: int
    joint_ids: list[int]  # every leg's joints, leg after leg
    legs: range  # batch indices of its legs
    kernel: Callable[..., list]
    shared: bool  # True: the batch owns the client; False: a plain Leg (which owns it) is the world


class LegBatch:
    """``n`` legs of one model stepped together, each with the numbers of a :class:`Leg` alone.

    Much of the time of a lone leg's 10 Hz step is PyBullet's per-call cost (reading the joint states,
    setting the torques and stepping the world, 100 times). So legs of a one-joint model are branches
    of one multibody (``legs_per_world`` of them on a fixed root, overlapping in space: they have no
    collision shapes; each copy's welded base link is merged into the root, so the body holds only
    the moving links), and each 1 ms step of all of them is one joint-state read, one torque write and
    one ``stepSimulation`` (:func:`testbed.kernel.build_kernel` with ``n_legs``). What is left per leg
    is the muscles' Python arithmetic and PyBullet's work per link, about half each at 8 legs per body
    (profiled for issue 14).
    The fixed root decouples the branches' dynamics and each leg runs the one-leg arithmetic, so the
    muscle lengths (and everything the sensors see) are bit for bit those of a leg alone (16 legs over
    3000 steps of strong babbling: no difference at all). The constraint rows of all branches are
    solved together, and the solver iterates until all of them have converged; a one-joint leg's
    joint-limit row settles in its first iteration, so extra iterations leave it alone, but a held
    foot's constraint needs several, and while a leg of the body is held a knee resting on its stop
    elsewhere in the body can differ by an ulp of its angle (below 1e-19 rad measured; its muscle
    lengths stayed identical). A leg with two or more joints has rows of its own that need several
    iterations, and there the shared solve changes its numbers at float rounding, growing to 1e-2 rad
    within 100 s (measured on ``six_muscle``): such legs each get their own client
    (``legs_per_world=1``, a plain :class:`Leg` each), which gives bit-identical numbers for any model.

    Every leg can be reset, held and released on its own, and :meth:`step` may advance any subset;
    a leg left out keeps its state exactly (in a shared body its joint state is put back afterwards).

    Args:
        model: Model name or a loaded :class:`ModelSpec`.
        n: Number of legs (>= 1).
        legs_per_world: Legs per PyBullet client (1 to 32); default :data:`LEGS_PER_BODY` for a
            one-joint model, 1 otherwise (more than 1 is refused for those).
        gravity: Gravitational acceleration [m/s^2] along -z.
        kernel: The inner loop, as for :class:`Leg` (``"reference"`` only with ``legs_per_world=1``).
    """

    def __init__(
        self,
        model: str | ModelSpec = "original",
        n: int = 1,
        *,
        legs_per_world: int | None = None,
        gravity: float = 9.81,
        kernel: str = "compiled",
    ):
        self.spec = model if isinstance(model, ModelSpec) else load_model(model)
        act = self.spec.muscles
        # Leg.step's activation factors exp(-dt / tau) while rising and falling, computed once for every step
        self._alphas = (math.exp(-PHYSICS_DT / act.tau_act), math.exp(-PHYSICS_DT / act.tau_deact))
        self._build = _kernel_builder(kernel)
        self._kernel_name = kernel
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"a LegBatch needs n >= 1 legs, got {n!r}")
        one_joint = len(self.spec.joints) == 1
        per = (LEGS_PER_BODY if one_joint else 1) if legs_per_world is None else legs_per_world
        if isinstance(per, bool) or not isinstance(per, (int, np.integer)) or not 1 <= per <= _MAX_LEGS_PER_BODY:
            raise ValueError(f"legs_per_world must be an int in [1, {_MAX_LEGS_PER_BODY}], got {legs_per_world!r}")
        if per > 1 and not one_joint:
            raise ValueError(
                f"legs of the {self.spec.name} model ({len(self.spec.joints)} joints) cannot share a PyBullet body: "
                "the shared constraint solve would change their numbers; use legs_per_world=1"
            )
        if per > 1 and kernel == "reference":
            raise ValueError("the reference kernel steps one leg per world: use legs_per_world=1 with it")
        self.n, self.legs_per_world = int(n), int(per)
        self._worlds: list[_World] = []
        self._legs: list[Leg] = []
        self.lengths_fine = np.zeros((self.n, FINE_STEPS, self.spec.muscles.n_muscles))
        try:
            for start in range(0, self.n, self.legs_per_world):
                self._add_world(range(start, min(start + self.legs_per_world, self.n)), gravity)
        except Exception:
            self.close()
            raise
        self.time = np.zeros(self.n)
        for i in range(self.n):
            self._sync_fine(i)

    def _add_world(self, legs: range, gravity: float) -> None:
        if len(legs) == 1:
            leg = Leg(self.spec, gravity=gravity, kernel=self._kernel_name)
            self._legs.append(leg)
            self._worlds.append(_World(leg._client, leg._body, leg._joint_ids, legs, leg._kernel, shared=False))
            return
        cid = _connect(False, gravity)
        self._worlds.append(_World(cid, -1, [], legs, _batch_only, shared=True))  # closed on failure
        body, joint_ids = _load_branches(self.spec, len(legs), cid)
        world = self._worlds[-1]
        world.body, world.joint_ids = body, [j for ids in joint_ids for j in ids]
        world.kernel = self._build(self.spec, N_SUBSTEPS, N_SUBSTEPS // FINE_STEPS, n_legs=len(legs))
        self._legs += [Leg._in_body(self.spec, cid, body, ids) for ids in joint_ids]

    def _sync_fine(self, i: int) -> None:
        """Make leg ``i``'s ``lengths_fine`` a view of the batch's rows (the kernels write there)."""
        self.lengths_fine[i] = self._legs[i].lengths_fine
        self._legs[i].lengths_fine = self.lengths_fine[i]

    # ----------------------------------------------------------------------------------- lifecycle
    @property
    def model(self) -> str:
        return self.spec.name

    @property
    def n_muscles(self) -> int:
        return self.spec.muscles.n_muscles

    @property
    def n_joints(self) -> int:
        return len(self.spec.joints)

    def close(self) -> None:
        """Disconnect every client (idempotent)."""
        for leg in self._legs:
            leg.close()
        for world in self._worlds:
            if world.shared and world.client >= 0:
                try:
                    p.disconnect(physicsClientId=world.client)
                except p.error:
                    pass
                world.client = -1

    def __enter__(self) -> LegBatch:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    def _index(self, index: Any) -> list[int]:
        """All legs (None), one index, distinct indices or an (n,) bool mask, as a list of leg indices."""
        if index is None:
            return list(range(self.n))
        idx = np.asarray(index)
        if idx.dtype == bool:
            if idx.shape != (self.n,):
                raise ValueError(f"a leg mask must have shape ({self.n},), got {idx.shape}")
            return np.flatnonzero(idx).tolist()
        idx = idx.reshape(-1)
        if idx.size and not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"leg indices must be ints, got {index!r}")
        out = idx.astype(int).tolist()
        if any(not 0 <= i < self.n for i in out):
            raise ValueError(f"leg indices must lie in [0, {self.n}), got {out}")
        if len(set(out)) != len(out):
            raise ValueError(f"leg indices repeat: {out}")
        return out

    def reset(self, index: Any = None, seed: Any = None, angles: Any = None) -> None:
        """Put some legs (default all) at rest, as :meth:`Leg.reset` does for each.

        Args:
            index: Which legs (see :meth:`step`).
            seed: None, or one seed per reset leg (a sequence; an int for a single leg): draws that
                leg's starting posture.
            angles: None, or (k, J) starting angles of the k reset legs ((J,) for a single leg).
        """
        idx = self._index(index)
        seeds = [None] * len(idx) if seed is None else np.atleast_1d(np.asarray(seed, dtype=object)).tolist()
        if len(seeds) != len(idx):
            raise ValueError(f"give one seed per reset leg ({len(idx)}), got {len(seeds)}")
        q0 = [None] * len(idx) if angles is None else np.asarray(angles, dtype=float).reshape(len(idx), -1)
        for k, i in enumerate(idx):
            self._legs[i].reset(seed=seeds[k], angles=q0[k])
            self._sync_fine(i)
            self.time[i] = 0.0

    # ----------------------------------------------------------------------------------------- hold
    @property
    def held(self) -> np.ndarray:
        """(n,) bool: which legs have their foot held (:meth:`Leg.hold`)."""
        return np.array([leg.held for leg in self._legs])

    def hold(self, index: Any = None, max_force: float = HOLD_MAX_FORCE) -> None:
        """Fix the foot of some legs (default all) where it is (:meth:`Leg.hold`)."""
        for i in self._index(index):
            self._legs[i].hold(max_force)

    def release(self, index: Any = None) -> None:
        """Let go of some legs' feet (default all; idempotent)."""
        for i in self._index(index):
            self._legs[i].release()

    # ----------------------------------------------------------------------------------------- load
    @property
    def load(self) -> np.ndarray:
        """(n, J) the external joint torques [N m] on every leg (:meth:`Leg.apply_load`)."""
        return np.array([leg._load for leg in self._legs])

    def apply_load(self, torque: float | np.ndarray, index: Any = None) -> None:
        """Apply an external joint torque to some legs (default all) from their next step on.

        Args:
            torque: As :meth:`Leg.apply_load` for every chosen leg (a number loads the knee, a (J,)
                array every joint), or (k, J): one row per chosen leg.
            index: Which legs (see :meth:`step`).
        """
        idx = self._index(index)
        arr = np.asarray(torque, dtype=float)
        rows = arr if arr.ndim == 2 else np.broadcast_to(arr, (len(idx), *arr.shape))
        if len(rows) != len(idx):
            raise ValueError(f"give one load row per chosen leg ({len(idx)}), got {len(rows)}")
        for i, row in zip(idx, rows, strict=True):
            self._legs[i].apply_load(row)

    # ---------------------------------------------------------------------------------------- step
    def step(self, u: np.ndarray, index: Any = None) -> None:
        """Hold excitations for one 10 Hz sample on some legs (default all), as :meth:`Leg.step` each.

        Args:
            u: (k, M) excitations, one row per stepped leg (clipped to [0, 1]; NaN or inf refused).
            index: None (all n legs, in order), a leg index, distinct indices or an (n,) bool mask;
                the other legs keep their state.

        Afterwards :attr:`lengths_fine` (n, K, M) holds every leg's muscle lengths over its last interval.
        """
        idx = self._index(index)
        arr = np.asarray(u, dtype=float)
        if arr.shape != (len(idx), self.n_muscles):
            raise ValueError(
                f"u must have shape ({len(idx)}, {self.n_muscles}) (stepped legs x the {self.model} model's "
                f"muscles {', '.join(self.spec.muscle_names)}); got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise ValueError(
                f"u must be finite, got non-finite rows {np.flatnonzero(~np.isfinite(arr).all(1)).tolist()}"
            )
        rows = dict(zip(idx, np.clip(arr, 0.0, 1.0), strict=True))
        for world in self._worlds:
            if any(i in rows for i in world.legs):
                self._step_world(world, rows)

    def _step_world(self, world: _World, rows: dict[int, np.ndarray]) -> None:
        m = self.n_muscles
        frozen = [i for i in world.legs if i not in rows]
        saved = [self._save(i) for i in frozen]
        u, a = [], []
        for i in world.legs:
            leg = self._legs[i]
            u += rows.get(i, leg._u).tolist()
            a += leg._a
        # Exact first-order activation for a held excitation, as Leg.step: one of two factors per muscle.
        rising, falling = self._alphas
        alpha = [rising if x > y else falling for x, y in zip(u, a, strict=True)]
        fine = (
            self.lengths_fine[world.legs.start]
            if len(world.legs) == 1
            else self.lengths_fine[world.legs.start : world.legs.stop]
        )
        loads = [x for i in world.legs for x in self._legs[i]._load]
        ext = loads if any(loads) else None
        out = world.kernel(world.body, world.client, world.joint_ids, u, alpha, a, fine, ext)
        for k, i in enumerate(world.legs):
            if i in rows:
                leg = self._legs[i]
                leg._u, leg._a = rows[i], out[k * m : (k + 1) * m]
                leg.time += SAMPLE_DT
                self.time[i] = leg.time
        for i, state in zip(frozen, saved, strict=True):
            self._restore(i, state)

    def _save(self, i: int) -> tuple[list[tuple[float, float]], np.ndarray]:
        leg = self._legs[i]
        states = p.getJointStates(leg._body, leg._joint_ids, physicsClientId=leg._client)
        return [(s[0], s[1]) for s in states], self.lengths_fine[i].copy()

    def _restore(self, i: int, state: tuple[list[tuple[float, float]], np.ndarray]) -> None:
        """Put a leg that its shared body stepped along back where it was (its q and dq are its whole state)."""
        leg = self._legs[i]
        for jid, (q, dq) in zip(leg._joint_ids, state[0], strict=True):
            p.resetJointState(leg._body, jid, q, dq, physicsClientId=leg._client)
        self.lengths_fine[i] = state[1]

    # ------------------------------------------------------------------------------------- getters
    def _joint_states(self) -> list[tuple]:
        out: list[tuple] = []
        for world in self._worlds:
            out += p.getJointStates(world.body, world.joint_ids, physicsClientId=world.client)
        return out

    def joint_angles(self) -> np.ndarray:
        """(n, J) joint angles [rad]."""
        return np.array([s[0] for s in self._joint_states()]).reshape(self.n, self.n_joints)

    def joint_velocities(self) -> np.ndarray:
        """(n, J) joint angular velocities [rad/s]."""
        return np.array([s[1] for s in self._joint_states()]).reshape(self.n, self.n_joints)

    def knee_angles(self) -> np.ndarray:
        """(n,) knee angles [rad]."""
        return self.joint_angles()[:, self.spec.joint_names.index("knee")]

    def muscle_lengths(self) -> np.ndarray:
        """(n, M) muscle-tendon path lengths [m]."""
        return self.spec.muscle_lengths(self.joint_angles())

    def activations(self) -> np.ndarray:
        """(n, M) current activations."""
        return np.array([leg._a for leg in self._legs])

    def excitations(self) -> np.ndarray:
        """(n, M) excitations held during each leg's last sample."""
        return np.array([leg._u for leg in self._legs])


def _branch_urdf(spec: ModelSpec, n: int) -> str:
    """URDF text of ``n`` copies of the model's leg on one fixed root, at the same place.

    Links and joints of copy ``i`` are named ``<name>_<i>``; each copy's base link hangs from the root
    by a fixed joint with no offset, so every copy sees the frames of the leg alone.
    """
    robot = ET.parse(spec.urdf).getroot()
    links, joints = robot.findall("link"), robot.findall("joint")
    children = {j.find("child").get("link") for j in joints}
    base = next(link.get("name") for link in links if link.get("name") not in children)
    out = ET.Element("robot", name=f"{robot.get('name')}_x{n}")
    root = ET.SubElement(ET.SubElement(out, "link", name="batch_root"), "inertial")
    ET.SubElement(root, "mass", value="1.0")
    ET.SubElement(root, "inertia", ixx="0.001", iyy="0.001", izz="0.001", ixy="0", ixz="0", iyz="0")
    for i in range(n):
        for link in links:
            copy = ET.fromstring(ET.tostring(link))
            copy.set("name", f"{link.get('name')}_{i}")
            for mesh in copy.iter("mesh"):  # the file is loaded from elsewhere: make mesh paths absolute
                mesh.set("filename", str((spec.urdf.parent / mesh.get("filename")).resolve()))
            out.append(copy)
        mount = ET.SubElement(out, "joint", name=f"batch_mount_{i}", type="fixed")
        ET.SubElement(mount, "parent", link="batch_root")
        ET.SubElement(mount, "child", link=f"{base}_{i}")
        for joint in joints:
            copy = ET.fromstring(ET.tostring(joint))
            copy.set("name", f"{joint.get('name')}_{i}")
            for end in ("parent", "child"):
                copy.find(end).set("link", f"{joint.find(end).get('link')}_{i}")
            out.append(copy)
    return ET.tostring(out, encoding="unicode")


def _load_branches(spec: ModelSpec, n: int, cid: int) -> tuple[int, list[list[int]]]:
    """Load ``n`` legs as branches of one fixed body into client ``cid``: the body and each leg's joints."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{spec.name}_x{n}.urdf"
        path.write_text(_branch_urdf(spec, n))
        # Merging each copy's welded base link into the root leaves its moving links hanging from
        # the fixed base as in a leg alone (the same numbers: a fixed parent's offsets only ever meet
        # zero velocities), and a body of half the links steps about a quarter faster. A model with
        # fixed joints of its own is not merged: that would fuse its links' inertias.
        own_fixed = any(j.get("type") == "fixed" for j in ET.parse(spec.urdf).getroot().iter("joint"))
        flags = 0 if own_fixed else p.URDF_MERGE_FIXED_LINKS
        with _quiet_stdout():  # PyBullet prints every merge to the C stdout
            body = p.loadURDF(str(path), useFixedBase=True, flags=flags, physicsClientId=cid)
    names = _joint_names(body, cid)
    _free_links(body, cid)
    for k in range(-1, len(names)):  # no link of one leg may ever touch another's
        p.setCollisionFilterGroupMask(body, k, 0, 0, physicsClientId=cid)
    return body, [[names.index(f"{j.name}_{i}") for j in spec.joints] for i in range(n)]


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Send file descriptor 1 (what C code prints to) to the null device for the block, if it can."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError):  # no fd 1 (or a closed sys.stdout): nothing to silence
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        _flush_c_stdout()  # into the null device: C's stdout is block-buffered when fd 1 is a pipe
        os.dup2(saved, 1)
        os.close(saved)


def _flush_c_stdout() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # no C library to ask this way (Windows)
        pass
