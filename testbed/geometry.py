"""Muscle path geometry in the sagittal plane: lengths and moment arms from joint angles.

A muscle path is a chain of attachment points (origin, via points, insertion), each fixed in one body,
optionally with a wrap around a joint: a circle of given radius centred on the joint axis, which the
path goes around on one side (a patella- or condyle-like pulley). Every segment crosses at most one
joint, so a muscle's length is a constant (its same-body segments) plus one function per crossed joint
of that joint's angle alone. These functions are tabulated once on a fine grid; the plant reads
length and moment arm by linear interpolation, which keeps the 1 kHz physics loop cheap while the
numbers still come from the path geometry, never from a hand-tuned torque table.

Frames: x anterior, z up, y the joint axes. A joint with axis sign ``s`` (``+1`` for +y, ``-1`` for -y)
rotates its child by ``s * q`` about +y. The moment arm of muscle j about joint i is
``r_ji = -dl_j/dq_i``: positive when the muscle's tension drives q_i up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def rotate_y(points: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
    """Rotate (..., 2) points given as (x, z) about +y by ``angle`` (broadcast over leading axes)."""
    c, s = np.cos(angle), np.sin(angle)
    x, z = points[..., 0], points[..., 1]
    return np.stack([x * c + z * s, -x * s + z * c], axis=-1)


def wrapped_length(p: np.ndarray, d: np.ndarray, radius: float, side: np.ndarray) -> np.ndarray:
    """Shortest planar path from ``p`` to ``d`` around a circle at the origin, passing on one side.

    The path travels around the centre in the sense that passes the side ``side`` of the centre when
    leaving ``p`` (clockwise or anticlockwise, fixed by ``p`` and ``side``). It is the straight segment
    where that segment stays outside the circle and sweeps less than half a turn in that sense;
    otherwise it runs tangent - arc - tangent around the circle (a pulley, like the patella).

    Args:
        p: (N, 2) start points (x, z) relative to the circle centre.
        d: (N, 2) end points.
        radius: Circle radius in metres.
        side: (2,) unit vector: the side of the centre the path passes when leaving ``p``.

    Returns:
        (N,) path lengths.
    """
    p = np.atleast_2d(p)
    d = np.atleast_2d(d)
    dp = np.linalg.norm(p, axis=-1)
    dd = np.linalg.norm(d, axis=-1)
    if np.any(dp <= radius) or np.any(dd <= radius):
        raise ValueError("an attachment point lies inside the wrap circle")
    seg = d - p
    seg_len = np.linalg.norm(seg, axis=-1)
    # Sense of travel around the centre: -1 clockwise, +1 anticlockwise.
    sigma = np.sign(p[:, 0] * side[1] - p[:, 1] * side[0])
    sigma[sigma == 0] = 1.0
    # The straight segment is the path if it keeps outside the circle and sweeps less than half a
    # turn in the sense of travel (otherwise it passes the centre on the wrong side).
    t_star = np.clip(-np.einsum("ij,ij->i", p, seg) / seg_len**2, 0.0, 1.0)
    nearest = np.linalg.norm(p + t_star[:, None] * seg, axis=-1)
    sweep = sigma * (p[:, 0] * d[:, 1] - p[:, 1] * d[:, 0])
    straight = (nearest >= radius) & (sweep > 0.0)
    phi_p = np.arctan2(p[:, 1], p[:, 0])
    phi_d = np.arctan2(d[:, 1], d[:, 0])
    start = phi_p + sigma * np.arccos(radius / dp)
    end = phi_d - sigma * np.arccos(radius / dd)
    arc = np.mod(sigma * (end - start), 2.0 * math.pi)
    wrapped = np.sqrt(dp**2 - radius**2) + radius * arc + np.sqrt(dd**2 - radius**2)
    return np.where(straight, seg_len, wrapped)


@dataclass(frozen=True)
class JointCrossing:
    """One segment of a muscle path that crosses a joint (from a parent-body point to a child-body point)."""

    joint: int
    parent_point: np.ndarray  # (3,) in the joint frame (parent frame shifted to the joint origin)
    child_point: np.ndarray  # (3,) in the child frame (origin at the joint)
    axis_sign: float
    wrap_radius: float | None = None
    wrap_side: np.ndarray | None = None  # (2,) unit (x, z) in the parent frame

    def length(self, q: np.ndarray) -> np.ndarray:
        """Segment length for joint angles ``q`` (N,)."""
        q = np.asarray(q, dtype=float)
        p2 = np.broadcast_to(self.parent_point[[0, 2]], q.shape + (2,))
        d2 = rotate_y(self.child_point[[0, 2]], self.axis_sign * q)
        dy = self.child_point[1] - self.parent_point[1]
        if self.wrap_radius is None:
            planar = np.linalg.norm(d2 - p2, axis=-1)
        else:
            planar = wrapped_length(p2.reshape(-1, 2), d2.reshape(-1, 2), self.wrap_radius, self.wrap_side)
            planar = planar.reshape(q.shape)
        return np.sqrt(planar**2 + dy**2)


@dataclass(frozen=True)
class PathTable:
    """A muscle's length split as ``constant + sum_i g_i(q_i)``, each g_i tabulated on a uniform grid.

    Attributes:
        constant: Length of the segments that stay within one body (m).
        joints: Indices of the joints the path crosses.
        grid_start: Per crossed joint, the first grid angle (rad).
        grid_step: Grid spacing (rad), shared by all tables.
        lengths: Per crossed joint, g_i on the grid (m).
        arms: Per crossed joint, the moment arm -dg_i/dq_i on the grid (m).
    """

    constant: float
    joints: tuple[int, ...]
    grid_start: tuple[float, ...]
    grid_step: float
    lengths: tuple[np.ndarray, ...]
    arms: tuple[np.ndarray, ...]

    def length(self, q: np.ndarray) -> np.ndarray:
        """Muscle length for joint angles ``q`` of shape (..., n_joints)."""
        q = np.asarray(q, dtype=float)
        total = np.full(q.shape[:-1], self.constant)
        for i, start, table in zip(self.joints, self.grid_start, self.lengths, strict=True):
            total = total + self._interp(q[..., i], start, table)
        return total

    def moment_arms(self, q: np.ndarray, n_joints: int) -> np.ndarray:
        """Moment arms (..., n_joints) for joint angles ``q`` (..., n_joints); zero for joints not crossed."""
        q = np.asarray(q, dtype=float)
        out = np.zeros(q.shape[:-1] + (n_joints,))
        for i, start, table in zip(self.joints, self.grid_start, self.arms, strict=True):
            out[..., i] = self._interp(q[..., i], start, table)
        return out

    def _interp(self, qi: np.ndarray, start: float, table: np.ndarray) -> np.ndarray:
        x = (qi - start) / self.grid_step
        k = np.clip(np.floor(x).astype(int), 0, len(table) - 2)
        w = x - k
        return table[k] * (1.0 - w) + table[k + 1] * w


def tabulate(
    constant: float,
    crossings: list[JointCrossing],
    limits: list[tuple[float, float]],
    step: float = math.radians(0.05),
    margin: float = math.radians(15.0),
) -> PathTable:
    """Tabulate each crossing over its joint's range (plus a margin for slight limit overshoot)."""
    starts, lengths, arms, joints = [], [], [], []
    for c in crossings:
        lo, hi = limits[c.joint]
        grid = np.arange(lo - margin, hi + margin + step / 2, step)
        g = c.length(grid)
        h = 1e-6
        arm = -(c.length(grid + h) - c.length(grid - h)) / (2 * h)
        starts.append(float(grid[0]))
        lengths.append(g)
        arms.append(arm)
        joints.append(c.joint)
    return PathTable(constant, tuple(joints), tuple(starts), step, tuple(lengths), tuple(arms))
