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


def build_kernel(spec: ModelSpec, n_substeps: int, fine_every: int, n_legs: int = 1) -> Kernel:
    """Compile the inner loop for ``spec``, for one leg or for ``n_legs`` legs of one PyBullet body.

    The returned function ``kernel(body, cid, jids, u, alpha, a, fine_out, ext=None)`` runs
    ``n_substeps`` physics steps with excitations ``u`` held, activation decay factors ``alpha`` and
    starting activations ``a`` (lists of floats), writes the muscle lengths at every ``fine_every``-th
    step into the rows of ``fine_out`` (the last row: after the last step) and returns the final
    activations. ``ext`` is a list of one external joint torque [N m] per joint (the world pushing the
    leg, :meth:`testbed.plant.Leg.apply_load`), added to the muscles' torques at every step; None is
    no load.

    With ``n_legs`` > 1 the legs are branches of one body (see :class:`testbed.plant.LegBatch`):
    ``jids`` lists every leg's joints leg after leg, ``u``, ``alpha`` and ``a`` every leg's muscles
    (and ``ext`` every leg's joints) leg after leg, ``fine_out`` is (n_legs, K, M), and each 1 ms
    step reads all legs' joint states in one call, applies all torques in one call and steps the
    world once. Each leg's arithmetic is the one-leg code with its own variable names, so its
    numbers are those of a leg alone.
    """
    grid = _grid(spec)
    tables: dict[str, list[float]] = {}
    for k, path in enumerate(spec.paths):
        for c in range(len(path.joints)):
            for kind, table in (("L", path.lengths[c]), ("R", path.arms[c])):
                tables[f"{kind}{k}_{c}"] = table.tolist()
                # The step to the next grid point, the same subtraction the interpolation needs.
                tables[f"D{kind}{k}_{c}"] = (table[1:] - table[:-1]).tolist()
    legs = [_LegNames(spec, leg, n_legs) for leg in range(n_legs)]
    nm = spec.muscles.n_muscles
    lines = [
        "def kernel(body, cid, jids, u, alpha, a, fine_out, ext=None):",
        "    get_state = _p.getJointState; get_states = _p.getJointStates",
        "    set_control = _p.setJointMotorControlArray",
        "    step_sim = _p.stepSimulation; exp = _exp; TORQUE = _p.TORQUE_CONTROL",
        # setJointMotorControlArray takes its arguments positionally only with all of them (keywords
        # cost PyBullet twice the time); targets and gains are ignored under torque control.
        f"    Z = (0.0,) * {len(spec.joints) * n_legs}",
    ]
    for leg in legs:
        lines += [f"    {leg.u(k)} = u[{leg.m0 + k}]; {leg.al(k)} = alpha[{leg.m0 + k}]; {leg.a(k)} = a[{leg.m0 + k}]"
                  for k in range(nm)]  # fmt: skip
    for leg in legs:
        lines += [f"    {leg.L(k)} = 0.0" for k in range(nm)]
    for leg in legs:
        lines += [
            f"    {leg.e(j)} = 0.0 if ext is None else float(ext[{leg.j0 + j}]) + 0.0" for j in range(len(spec.joints))
        ]
    lines += [
        f"    {kind}T{k}_{c}, D{kind}{k}_{c} = _T['{kind}{k}_{c}'], _T['D{kind}{k}_{c}']"
        for k, path in enumerate(spec.paths)
        for c in range(len(path.joints))
        for kind in ("L", "R")
    ]
    lines += [f"    for k in range({n_substeps}):", f"        if k and k % {fine_every} == 0:"]
    lines += [f"            {leg.fine('k // ' + str(fine_every) + ' - 1')} = ({leg.all_lengths()},)" for leg in legs]
    # positional arguments throughout: PyBullet parses keywords slowly
    lines += _read_states(spec, grid, legs, "        ")
    for leg in legs:
        lines += _muscle_lines(spec, leg, "        ")
    torques = ", ".join(leg.t(j) for leg in legs for j in range(len(spec.joints)))
    lines += [
        f"        set_control(body, jids, TORQUE, Z, Z, ({torques},), Z, Z, cid)",
        "        step_sim(cid)",
    ]
    # The lengths at the end of the interval, after the last step: the sample the sensors report.
    lines += _read_states(spec, grid, legs, "    ")
    lines += [f"    {leg.fine('-1')} = ({', '.join(_length_expr(spec, leg, k) for k in range(nm))},)" for leg in legs]
    lines += [f"    return [{', '.join(leg.a(k) for leg in legs for k in range(nm))}]"]
    namespace = {"_p": p, "_exp": math.exp, "_T": tables}
    name = spec.name if n_legs == 1 else f"{spec.name} x{n_legs}"
    exec(compile("\n".join(lines), f"<softleg kernel {name}>", "exec"), namespace)  # noqa: S102
    return namespace["kernel"]


class _LegNames:
    """The generated code's variable names for one leg of a kernel (plain names for a one-leg kernel)."""

    def __init__(self, spec: ModelSpec, leg: int, n_legs: int) -> None:
        self.leg, self.n_legs = leg, n_legs
        self.sfx = "" if n_legs == 1 else f"_{leg}"
        self.m0, self.j0 = leg * spec.muscles.n_muscles, leg * len(spec.joints)
        self.n_muscles = spec.muscles.n_muscles

    def __getattr__(self, kind: str):
        if kind in ("u", "al", "a", "L", "q", "w", "i", "f", "t", "e"):
            return lambda k: f"{kind}{k}{self.sfx}"
        raise AttributeError(kind)

    def r(self, k: int, c: int) -> str:
        return f"r{k}_{c}{self.sfx}"

    def fine(self, row: str) -> str:
        return f"fine_out[{row}]" if self.n_legs == 1 else f"fine_out[{self.leg}, {row}]"

    def all_lengths(self) -> str:
        return ", ".join(self.L(k) for k in range(self.n_muscles))


def _read_states(spec: ModelSpec, grid: list, legs: list[_LegNames], indent: str) -> list[str]:
    """Lines that read the joint states and locate each angle on its table grid."""
    nj = len(spec.joints)
    one = nj == 1 and len(legs) == 1
    # Unpacking the (angle, velocity, reaction, torque) tuples costs less than indexing each twice.
    states = ", ".join(f"({leg.q(j)}, {leg.w(j)}, _, _)" for leg in legs for j in range(nj))
    out = [
        f"{indent}{states[1:-1]} = get_state(body, jids[0], cid)"
        if one
        else f"{indent}{states}, = get_states(body, jids, cid)"
    ]
    for leg in legs:
        for j in range(nj):
            start, inv_h, kmax = float(grid[j][0]), float(grid[j][1]), int(grid[j][2])
            q, i, f = leg.q(j), leg.i(j), leg.f(j)
            out += [
                f"{indent}x = ({q} - {start!r}) * {inv_h!r}; {i} = int(x)",
                f"{indent}if {i} < 0: {i} = 0",
                f"{indent}elif {i} > {kmax}: {i} = {kmax}",
                f"{indent}{f} = x - {i}",
            ]
    return out


def _length_expr(spec: ModelSpec, leg: _LegNames, k: int) -> str:
    """The expression of muscle ``k``'s length at the current state of ``leg``."""
    path = spec.paths[k]
    terms = [repr(float(path.constant))] if float(path.constant) != 0.0 else []
    for c, joint in enumerate(path.joints):
        i, f = leg.i(joint), leg.f(joint)
        terms.append(f"LT{k}_{c}[{i}] + {f} * DL{k}_{c}[{i}]")
    return " + ".join(terms)


def _muscle_lines(spec: ModelSpec, leg: _LegNames, indent: str) -> list[str]:
    """One leg's joint torques for this 1 ms step: passive joint terms plus every muscle's pull."""
    m = spec.muscles
    lines = []
    for j in range(len(spec.joints)):
        stiff, neutral, damp = (float(v[j]) for v in (spec.joint_stiffness, spec.joint_neutral, spec.joint_damping))
        if stiff == 0.0 and damp == 0.0:  # e + -0.0 * (..) - 0.0 * w is e itself, e never being -0.0
            lines.append(f"{indent}{leg.t(j)} = {leg.e(j)}")
            continue
        lines.append(
            f"{indent}{leg.t(j)} = {leg.e(j)} + {-stiff!r} * ({leg.q(j)} - {neutral!r}) - {damp!r} * {leg.w(j)}"
        )
    for k, path in enumerate(spec.paths):
        a, u = leg.a(k), leg.u(k)
        lines.append(f"{indent}{a} = {u} + ({a} - {u}) * {leg.al(k)}")
        vel_terms = []
        for c, joint in enumerate(path.joints):
            i, f, r = leg.i(joint), leg.f(joint), leg.r(k, c)
            lines.append(f"{indent}{r} = RT{k}_{c}[{i}] + {f} * DR{k}_{c}[{i}]")
            vel_terms.append(f"{r} * {leg.w(joint)}")
        inv_l, inv_v, inv_w = (1.0 / float(v[k]) for v in (m.l_ref, m.v_ref, m.fl_width))
        ecc, slope = float(m.fv_eccentric[k]), float(m.fv_slope[k])
        # -(s) * c is s * (-c) exactly, and lh > 1.0 exactly when lh - 1.0 > 0.0: the same numbers as
        # muscle_force with fewer operations.
        lines += [
            f"{indent}{leg.L(k)} = {_length_expr(spec, leg, k)}",
            f"{indent}lh = {leg.L(k)} * {inv_l!r}",
            f"{indent}vh = ({' + '.join(vel_terms)}) * {-inv_v!r}",
            f"{indent}d = lh - 1.0",
            f"{indent}x = d * {inv_w!r}",
            f"{indent}F = {a} * exp(-x * x) * {ecc!r} / (1.0 + {ecc - 1.0!r} * exp({-slope!r} * vh))"
            f" + {float(m.damping[k])!r} * vh",
            f"{indent}if d > 0.0:",
            f"{indent}    F += {float(m.passive_stiffness[k])!r} * d * d",
            f"{indent}if F > 0.0:",
            f"{indent}    F *= {float(m.f_max[k])!r}",
        ]
        lines += [f"{indent}    {leg.t(joint)} += {leg.r(k, c)} * F" for c, joint in enumerate(path.joints)]
    return lines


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
