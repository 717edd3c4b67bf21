"""The 1 kHz inner loop of the plant, specialised to one model.

Python spends most of a small simulation's time interpreting, not computing: a loop over muscles that
calls numpy on 4-element arrays costs several microseconds per physics step, more than PyBullet's own
step. :func:`build_kernel` therefore writes the loop for one model as straight-line Python over plain
floats (every muscle and joint unrolled, every parameter a literal) and compiles it once. The numbers
are the same as :func:`testbed.muscles.muscle_force` and :class:`testbed.geometry.PathTable` compute;
:func:`reference_kernel` is the plain numpy version that tests hold the generated one to.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pybullet as p

from testbed.models import ModelSpec
from testbed.muscles import muscle_force

Kernel = Callable[..., list]


def _grid(spec: ModelSpec) -> list[tuple[float, float, int]]:
    """Per joint: first grid angle, inverse grid step, last valid left index (shared by all tables)."""
    out: list[tuple[float, float, int] | None] = [None] * len(spec.joints)
    for path in spec.paths:
        for joint, start, table in zip(path.joints, path.grid_start, path.lengths, strict=True):
            entry = (start, 1.0 / path.grid_step, len(table) - 2)
            if out[joint] is not None and out[joint] != entry:
                raise ValueError("path tables of one joint must share their grid")
            out[joint] = entry
    return [g if g is not None else (0.0, 1.0, 0) for g in out]


def build_kernel(spec: ModelSpec, n_substeps: int, fine_every: int) -> Kernel:
    """Compile the inner loop for ``spec``.

    The returned function ``kernel(body, cid, jids, u, alpha, a, fine_out, ext=None)`` runs
    ``n_substeps`` physics steps with excitations ``u`` held, activation decay factors ``alpha`` and
    starting activations ``a`` (lists of floats), writes the muscle lengths at every ``fine_every``-th
    step into the rows of ``fine_out`` (the last row: after the last step) and returns the final
    activations. ``ext`` is a list of one external joint torque [N m] per joint (the world pushing the
    leg, :meth:`testbed.plant.Leg.apply_load`), added to the muscles' torques at every step; None is
    no load.
    """
    m, nj, nm = spec.muscles, len(spec.joints), spec.muscles.n_muscles
    grid = _grid(spec)
    tables: dict[str, list[float]] = {}
    lines = [
        "def kernel(body, cid, jids, u, alpha, a, fine_out, ext=None):",
        "    get_state = _p.getJointState; get_states = _p.getJointStates",
        "    set_control = _p.setJointMotorControlArray",
        "    step_sim = _p.stepSimulation; exp = _exp; TORQUE = _p.TORQUE_CONTROL",
    ]
    lines += [f"    u{k} = u[{k}]; al{k} = alpha[{k}]; a{k} = a[{k}]" for k in range(nm)]
    lines += [f"    L{k} = 0.0" for k in range(nm)]
    lines += [f"    e{j} = 0.0 if ext is None else float(ext[{j}])" for j in range(nj)]
    lines += [
        f"    LT{k}_{c}, RT{k}_{c} = _T['L{k}_{c}'], _T['R{k}_{c}']"
        for k, path in enumerate(spec.paths)
        for c in range(len(path.joints))
    ]
    lines += [
        f"    for k in range({n_substeps}):",
        f"        if k and k % {fine_every} == 0:",
        f"            fine_out[k // {fine_every} - 1] = ({', '.join(f'L{k}' for k in range(nm))},)",
    ]

    def read_state(indent: str) -> list[str]:
        """Lines that read the joint states and locate each angle on its table grid."""
        out = [
            f"{indent}s = (get_state(body, jids[0], cid),)" if nj == 1 else f"{indent}s = get_states(body, jids, cid)"
        ]
        for j in range(nj):
            start, inv_h, kmax = float(grid[j][0]), float(grid[j][1]), int(grid[j][2])
            out += [
                f"{indent}q{j} = s[{j}][0]; w{j} = s[{j}][1]",
                f"{indent}x = (q{j} - {start!r}) * {inv_h!r}; i{j} = int(x)",
                f"{indent}if i{j} < 0: i{j} = 0",
                f"{indent}elif i{j} > {kmax}: i{j} = {kmax}",
                f"{indent}f{j} = x - i{j}; n{j} = i{j} + 1",
            ]
        return out

    lengths = []  # per muscle, the expression of its length at the current state
    for k, path in enumerate(spec.paths):
        terms = [repr(float(path.constant))]
        for c, joint in enumerate(path.joints):
            i, f = f"i{joint}", f"f{joint}"
            terms.append(f"LT{k}_{c}[{i}] + {f} * (LT{k}_{c}[n{joint}] - LT{k}_{c}[{i}])")
        lengths.append(" + ".join(terms))
    # positional arguments throughout: PyBullet parses keywords slowly
    lines += read_state("        ")
    for j in range(nj):
        stiff, neutral, damp = (float(v[j]) for v in (spec.joint_stiffness, spec.joint_neutral, spec.joint_damping))
        lines.append(f"        t{j} = e{j} + {-stiff!r} * (q{j} - {neutral!r}) - {damp!r} * w{j}")
    for k, path in enumerate(spec.paths):
        lines.append(f"        a{k} = u{k} + (a{k} - u{k}) * al{k}")
        vel_terms = []
        for c, joint in enumerate(path.joints):
            tables[f"L{k}_{c}"] = path.lengths[c].tolist()
            tables[f"R{k}_{c}"] = path.arms[c].tolist()
            i, f = f"i{joint}", f"f{joint}"
            lines.append(f"        r{k}_{c} = RT{k}_{c}[{i}] + {f} * (RT{k}_{c}[n{joint}] - RT{k}_{c}[{i}])")
            vel_terms.append(f"r{k}_{c} * w{joint}")
        inv_l, inv_v, inv_w = (1.0 / float(v[k]) for v in (m.l_ref, m.v_ref, m.fl_width))
        ecc, slope = float(m.fv_eccentric[k]), float(m.fv_slope[k])
        lines += [
            f"        L{k} = {lengths[k]}",
            f"        lh = L{k} * {inv_l!r}",
            f"        vh = -({' + '.join(vel_terms)}) * {inv_v!r}",
            f"        x = (lh - 1.0) * {inv_w!r}",
            f"        F = a{k} * exp(-x * x) * {ecc!r} / (1.0 + {ecc - 1.0!r} * exp({-slope!r} * vh))"
            f" + {float(m.damping[k])!r} * vh",
            "        if lh > 1.0:",
            f"            F += {float(m.passive_stiffness[k])!r} * (lh - 1.0) * (lh - 1.0)",
            "        if F > 0.0:",
            f"            F *= {float(m.f_max[k])!r}",
        ]
        lines += [f"            t{joint} += r{k}_{c} * F" for c, joint in enumerate(path.joints)]
    lines += [
        f"        set_control(body, jids, TORQUE, forces=({', '.join(f't{j}' for j in range(nj))},),"
        " physicsClientId=cid)",
        "        step_sim(cid)",
    ]
    # The lengths at the end of the interval, after the last step: the sample the sensors report.
    lines += read_state("    ")
    lines += [
        f"    fine_out[-1] = ({', '.join(lengths)},)",
        f"    return [{', '.join(f'a{k}' for k in range(nm))}]",
    ]
    namespace = {"_p": p, "_exp": math.exp, "_T": tables}
    exec(compile("\n".join(lines), f"<softleg kernel {spec.name}>", "exec"), namespace)  # noqa: S102
    return namespace["kernel"]


def reference_kernel(spec: ModelSpec, n_substeps: int, fine_every: int) -> Kernel:
    """The same loop written plainly with numpy: slow, and the definition the generated kernel meets."""

    def kernel(body, cid, jids, u, alpha, a, fine_out, ext=None):
        u, alpha, a = np.array(u), np.array(alpha), np.array(a)
        load = np.zeros(len(jids)) if ext is None else np.asarray(ext, dtype=float)
        lengths = np.zeros(len(u))
        for k in range(n_substeps):
            if k and k % fine_every == 0:
                fine_out[k // fine_every - 1] = lengths
            states = p.getJointStates(body, jids, physicsClientId=cid)
            q = np.array([s[0] for s in states])
            qd = np.array([s[1] for s in states])
            a = u + (a - u) * alpha
            lengths = spec.muscle_lengths(q)
            arms = spec.moment_arms(q)
            force = muscle_force(lengths, -arms @ qd, a, spec.muscles)
            tau = force @ arms - spec.joint_stiffness * (q - spec.joint_neutral) - spec.joint_damping * qd + load
            p.setJointMotorControlArray(body, jids, p.TORQUE_CONTROL, forces=tau.tolist(), physicsClientId=cid)
            p.stepSimulation(physicsClientId=cid)
        states = p.getJointStates(body, jids, physicsClientId=cid)
        fine_out[-1] = spec.muscle_lengths(np.array([s[0] for s in states]))
        return a.tolist()

    return kernel
