"""The plant's 1 kHz inner loop with its arithmetic compiled by numba (optional: ``pip install 'softleg[fast]'``).

:func:`testbed.kernel.build_kernel` writes the loop as straight-line Python: the fastest Python can
do, but for a batch of legs in one PyBullet body the muscles' arithmetic is still about half of a
step (issue 14). Here the same arithmetic runs as machine code, once per 1 ms step for every leg of
the body, between PyBullet's joint-state read, torque write and ``stepSimulation`` (which stay Python
calls: numba cannot call PyBullet). The operations are the generated kernel's, in its order, with
the C library's ``exp`` and no fast-math, so the numbers are bit for bit the same
(``tests/testbed/test_kernel_jit.py``). The parameters travel in three arrays built once per
model (joints, muscles, path tables); the compiled functions are cached on disk, so a compile (about
1.5 s) is paid once per install and number of legs per body. Without numba, or where it does not import
(a numpy newer than it supports), :class:`testbed.plant.Leg`'s default kernel is the generated one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pybullet as p

from testbed.kernel import Kernel, _grid
from testbed.models import ModelSpec

_JIT: dict[str, Any] = {}  # the compiled functions, made on first use (numba's import costs 0.2 s)
_TRIED = False  # True once available() has tried to import numba in this process

# Rows of the per-joint parameter array
_J_START, _J_INVH, _J_KMAX, _J_STIFF, _J_NEUTRAL, _J_DAMP, _J_PASSIVE = range(7)
# Rows of the per-muscle parameter array
(_M_CONST, _M_INVL, _M_NEGINVV, _M_INVW, _M_ECC, _M_ECCM1, _M_NEGSLOPE, _M_DAMP, _M_PSTIFF, _M_FMAX, _M_NPATH,
 _M_J0, _M_J1, _M_J2) = range(14)  # fmt: skip
_MAX_PATH_JOINTS = 3


def _params(spec: ModelSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(7, J) joint parameters, (14, M) muscle parameters, (4, M, C, G) tables L, DL, R, DR.

    Each value is the Python float the generated kernel writes as a literal (``1.0 / l_ref``, ``ecc - 1.0``
    computed the same way), so the compiled arithmetic meets the same numbers.
    """
    nj, m = len(spec.joints), spec.muscles
    grid = _grid(spec)
    joints = np.zeros((7, nj))
    for j in range(nj):
        stiff, neutral, damp = (float(v[j]) for v in (spec.joint_stiffness, spec.joint_neutral, spec.joint_damping))
        joints[:, j] = (grid[j][0], grid[j][1], grid[j][2], -stiff, neutral, damp, stiff == 0.0 and damp == 0.0)
    nm = m.n_muscles
    muscles = np.zeros((14, nm))
    width = max(len(t) for path in spec.paths for t in path.lengths)
    tables = np.zeros((4, nm, _MAX_PATH_JOINTS, width))
    for k, path in enumerate(spec.paths):
        if len(path.joints) > _MAX_PATH_JOINTS:
            raise ValueError(f"the compiled kernel takes muscles over at most {_MAX_PATH_JOINTS} joints")
        ecc = float(m.fv_eccentric[k])
        muscles[:11, k] = (
            float(path.constant), 1.0 / float(m.l_ref[k]), -(1.0 / float(m.v_ref[k])), 1.0 / float(m.fl_width[k]),
            ecc, ecc - 1.0, -float(m.fv_slope[k]), float(m.damping[k]), float(m.passive_stiffness[k]),
            float(m.f_max[k]), len(path.joints),
        )  # fmt: skip
        for c, joint in enumerate(path.joints):
            muscles[_M_J0 + c, k] = joint
            for row, table in enumerate((path.lengths[c], path.arms[c])):
                values = np.asarray(table, dtype=float)
                tables[2 * row, k, c, : len(values)] = values
                tables[2 * row + 1, k, c, : len(values) - 1] = values[1:] - values[:-1]
    return joints, muscles, tables


def _locate(q: float, jp: np.ndarray, j: int) -> tuple[int, float]:
    """The left grid index of angle ``q`` on joint ``j``'s tables and the fraction past it."""
    x = (q - jp[_J_START, j]) * jp[_J_INVH, j]
    if x != x:
        raise ValueError("a joint angle is NaN")
    i = int(x)
    kmax = int(jp[_J_KMAX, j])
    if i < 0:
        i = 0
    elif i > kmax:
        i = kmax
    return i, x - i


def _length(k: int, mp: np.ndarray, tab: np.ndarray, idx: np.ndarray, frac: np.ndarray, base: int) -> float:
    """Muscle ``k``'s length, summed in the generated expression's order (constant first when non-zero)."""
    const = mp[_M_CONST, k]
    j = base + int(mp[_M_J0, k])
    out = tab[0, k, 0, idx[j]] if const == 0.0 else const + tab[0, k, 0, idx[j]]
    out = out + frac[j] * tab[1, k, 0, idx[j]]
    for c in range(1, int(mp[_M_NPATH, k])):
        j = base + int(mp[_M_J0 + c, k])
        out = out + tab[0, k, c, idx[j]]
        out = out + frac[j] * tab[1, k, c, idx[j]]
    return out


def _locate_all(states, jp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grid index and fraction of every joint in PyBullet's joint-state tuple (legs after legs)."""
    nj = jp.shape[1]
    idx, frac = np.empty(len(states), dtype=np.int64), np.empty(len(states))
    for s in range(len(states)):
        idx[s], frac[s] = _locate(states[s][0], jp, s % nj)
    return idx, frac


# Rows of the state array a kernel call keeps: u, alpha and activations, muscle lengths (per muscle of
# every leg), external and total joint torques (per joint of every leg).
_S_U, _S_ALPHA, _S_A, _S_L, _S_EXT, _S_TAU = range(6)


def _substep(states, step, st, fine, every, jp, mp, tab):
    """One 1 ms step of every leg: grid locations, activations, muscle lengths, forces and joint torques.

    ``states`` is PyBullet's joint-state tuple (every leg's joints); ``st`` the (6, W) state rows
    (``_S_*``), updated in place; at every ``every``-th ``step`` the previous lengths go to ``fine``.
    """
    nj, nm = jp.shape[1], mp.shape[1]
    nl = len(states) // nj
    if step > 0 and step % every == 0:
        for leg in range(nl):
            for k in range(nm):
                fine[leg, step // every - 1, k] = st[_S_L, leg * nm + k]
    idx, frac = _locate_all(states, jp)
    arms = np.empty(_MAX_PATH_JOINTS)  # a muscle's moment arms, read once for its velocity and its torques
    for leg in range(nl):
        jb, mb = leg * nj, leg * nm
        for j in range(nj):
            e = st[_S_EXT, jb + j]
            if jp[_J_PASSIVE, j] != 0.0:
                st[_S_TAU, jb + j] = e
            else:
                q, w = states[jb + j][0], states[jb + j][1]
                st[_S_TAU, jb + j] = e + jp[_J_STIFF, j] * (q - jp[_J_NEUTRAL, j]) - jp[_J_DAMP, j] * w
        for k in range(nm):
            u = st[_S_U, mb + k]
            act = u + (st[_S_A, mb + k] - u) * st[_S_ALPHA, mb + k]
            st[_S_A, mb + k] = act
            v = 0.0
            npath = int(mp[_M_NPATH, k])
            for c in range(npath):
                j = jb + int(mp[_M_J0 + c, k])
                arms[c] = tab[2, k, c, idx[j]] + frac[j] * tab[3, k, c, idx[j]]
                v = arms[c] * states[j][1] if c == 0 else v + arms[c] * states[j][1]
            length = _length(k, mp, tab, idx, frac, jb)
            st[_S_L, mb + k] = length
            lh = length * mp[_M_INVL, k]
            vh = v * mp[_M_NEGINVV, k]
            d = lh - 1.0
            x = d * mp[_M_INVW, k]
            f = act * math.exp(-x * x) * mp[_M_ECC, k] / (1.0 + mp[_M_ECCM1, k] * math.exp(mp[_M_NEGSLOPE, k] * vh))
            f = f + mp[_M_DAMP, k] * vh
            if d > 0.0:
                f += mp[_M_PSTIFF, k] * d * d
            if f > 0.0:
                f *= mp[_M_FMAX, k]
                for c in range(npath):
                    st[_S_TAU, jb + int(mp[_M_J0 + c, k])] += arms[c] * f
    return 0


def _final(states, fine, jp, mp, tab):
    """The lengths after the last step (the sample the sensors report) into the last row of ``fine``."""
    nj, nm = jp.shape[1], mp.shape[1]
    idx, frac = _locate_all(states, jp)
    for leg in range(len(states) // nj):
        for k in range(nm):
            fine[leg, fine.shape[1] - 1, k] = _length(k, mp, tab, idx, frac, leg * nj)
    return 0


def available() -> bool:
    """Whether numba imports here (it is optional: ``pip install 'softleg[fast]'``); tried once per process."""
    global _TRIED
    if not _TRIED:
        _TRIED = True
        try:
            _compiled()
        except ImportError:
            pass  # no numba: the generated kernel runs instead
    return "substep" in _JIT


def _compiled() -> dict[str, Callable]:
    """numba's dispatchers of the step functions above (imports numba; ImportError when it cannot)."""
    if "substep" not in _JIT:
        import numba

        jit = numba.njit(cache=True, nogil=True)
        # The helpers are module globals the step functions call: rebinding them makes those calls compiled.
        for name in ("_locate", "_length", "_locate_all"):
            globals()[name] = jit(globals()[name])
        _JIT.update(substep=jit(_substep), final=jit(_final), typeof=numba.typeof)
    return _JIT


def _entry(dispatcher, args: tuple) -> Callable:
    """The compiled entry point of ``dispatcher`` for the types of ``args`` (compiled, or loaded from the cache).

    Calling it skips numba's per-call type resolution, a third of a 3 us call here (PyBullet's nested
    joint-state tuple is slow to type); resolving the types costs about 0.3 ms, so it is done once.
    """
    return dispatcher.compile(tuple(_JIT["typeof"](x) for x in args))


def build_jit_kernel(spec: ModelSpec, n_substeps: int, fine_every: int, n_legs: int = 1) -> Kernel:
    """The inner loop of :func:`testbed.kernel.build_kernel` (same signature and numbers), arithmetic compiled."""
    try:
        jit = _compiled()
    except ImportError as err:
        raise RuntimeError(f"the jit kernel needs numba (pip install 'softleg[fast]'): {err}") from err
    substep_dispatch, final = jit["substep"], jit["final"]
    jp, mp, tab = _params(spec)
    nj, nm = len(spec.joints), spec.muscles.n_muscles
    get_states, set_control, step_sim = p.getJointStates, p.setJointMotorControlArray, p.stepSimulation
    torque = p.TORQUE_CONTROL
    zeros = [0.0] * (nj * n_legs)
    entry: list[Callable] = []  # the compiled step for this kernel's argument types, found on the first call

    def kernel(body, cid, jids, u, alpha, a, fine_out, ext=None):
        st = np.zeros((6, n_legs * max(nm, nj)))
        nu = nm * n_legs
        st[_S_U, :nu], st[_S_ALPHA, :nu], st[_S_A, :nu] = u, alpha, a
        if ext is not None:
            st[_S_EXT, : nj * n_legs] = np.asarray(ext, dtype=float) + 0.0
        fine = fine_out[None] if fine_out.ndim == 2 else fine_out
        tau = st[_S_TAU, : nj * n_legs]
        if not (fine.flags.c_contiguous and fine.dtype == np.float64 and fine.shape[0] == n_legs):
            raise ValueError(f"fine_out must be a C-contiguous float64 array of {n_legs} leg(s), got {fine.shape}")
        if not entry:
            entry.append(_entry(substep_dispatch, (get_states(body, jids, cid), 0, st, fine, fine_every, jp, mp, tab)))
        substep = entry[0]
        for k in range(n_substeps):
            substep(get_states(body, jids, cid), k, st, fine, fine_every, jp, mp, tab)
            set_control(body, jids, torque, zeros, zeros, tau.tolist(), zeros, zeros, cid)
            step_sim(cid)
        final(get_states(body, jids, cid), fine, jp, mp, tab)
        return st[_S_A, :nu].tolist()

    return kernel
