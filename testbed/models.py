"""The three leg models: rigid bodies and joints from the URDF, muscles from one TOML data file each.

``urdf/<model>.urdf`` describes bodies, joints and joint limits; ``urdf/<model>.toml`` beside it holds
the muscles (paper Table 1 parameters, Hill-curve shape, activation time constants) and their paths.
Both ship as package data (``testbed.urdf``). A malformed data file raises :class:`ModelFileError`
naming the file and the field.
"""

from __future__ import annotations

import functools
import math
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from testbed.geometry import JointCrossing, PathTable, tabulate
from testbed.muscles import MuscleParams

MODELS = ("original", "rflb", "six_muscle")

_HILL_KEYS = ("fl_width", "fv_eccentric", "fv_slope", "passive_stiffness", "damping")
_SIDES = {"anterior": (1.0, 0.0), "posterior": (-1.0, 0.0)}


class ModelFileError(ValueError):
    """A model data file or URDF that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class Joint:
    name: str
    parent: str
    child: str
    origin: np.ndarray  # (3,) in the parent frame
    axis_sign: float  # +1 for +y, -1 for -y
    lower: float
    upper: float

    @property
    def range(self) -> float:
        return self.upper - self.lower


@dataclass(frozen=True)
class ModelSpec:
    """Everything the plant needs to know about one model.

    Attributes:
        name: Model name.
        urdf: Path of the URDF file.
        data_file: Path of the TOML data file.
        joints: Actuated joints, in PyBullet joint order.
        muscles: Muscle parameters.
        paths: One :class:`PathTable` per muscle.
        reference_posture: (J,) joint angles [rad] at which muscle lengths lie near l_ref.
        sensors_per_muscle: Soft sensors on each muscle (paper: 10, or 20 for rflb).
        l_min: (M,) each muscle's shortest length over the range of motion [m].
        l_max: (M,) longest length over the range of motion [m].
        joint_stiffness: (J,) passive joint (capsule and ligament) stiffness [N m/rad].
        joint_neutral: (J,) angle the passive joint element pulls toward [rad].
        joint_damping: (J,) passive joint damping [N m s/rad].
        augmentation_sets: Independent sets of the proprioception net's mask bank (paper 3.3: the
            RFLB model used 1 + 3 sets, 120 masked copies; the others 1).
        babbling_max: (M,) each muscle's highest motor-babbling excitation (in (0, 1]): scales strong
            muscles down so that babbling explores the range instead of pinning a joint at a stop.
    """

    name: str
    urdf: Path
    data_file: Path
    joints: tuple[Joint, ...]
    muscles: MuscleParams
    paths: tuple[PathTable, ...]
    reference_posture: np.ndarray
    sensors_per_muscle: int
    l_min: np.ndarray
    l_max: np.ndarray
    joint_stiffness: np.ndarray
    joint_neutral: np.ndarray
    joint_damping: np.ndarray
    babbling_max: np.ndarray
    augmentation_sets: int = 1

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def muscle_names(self) -> tuple[str, ...]:
        return self.muscles.names

    @property
    def sensor_counts(self) -> tuple[int, ...]:
        """Sensors on each muscle, in muscle order (the sensors of one muscle are contiguous)."""
        return (self.sensors_per_muscle,) * len(self.muscle_names)

    @property
    def limits(self) -> np.ndarray:
        """(J, 2) lower and upper joint limits [rad]."""
        return np.array([[j.lower, j.upper] for j in self.joints])

    def muscle_lengths(self, q: np.ndarray) -> np.ndarray:
        """Muscle lengths (..., M) for joint angles (..., J) [rad]: path length minus rigid tendon."""
        return np.stack([p.length(q) for p in self.paths], axis=-1)

    def moment_arms(self, q: np.ndarray) -> np.ndarray:
        """Moment arms (..., M, J) [m] for joint angles (..., J); positive drives the joint angle up."""
        return np.stack([p.moment_arms(q, len(self.joints)) for p in self.paths], axis=-2)


def model_dir() -> Path:
    """Folder holding the shipped URDF and data files."""
    return Path(str(resources.files("testbed.urdf")))


def check_model_name(name: str) -> str:
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; valid models: {', '.join(MODELS)}")
    return name


@functools.cache
def load_model(name: str) -> ModelSpec:
    """Load a shipped model by name (cached: the spec is immutable)."""
    check_model_name(name)
    return load_model_file(model_dir() / f"{name}.toml")


def load_model_file(data_file: str | Path) -> ModelSpec:
    """Load a model from a TOML data file (its URDF is named inside, relative to the file)."""
    data_file = Path(data_file)
    try:
        raw = tomllib.loads(data_file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ModelFileError(f"{data_file}: no such model data file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError(f"{data_file}: not valid TOML ({exc})") from None
    f = _Fields(data_file, raw)
    urdf = data_file.parent / f.get("urdf", str)
    joints, bodies = _parse_urdf(urdf)
    joint_index = {j.name: i for i, j in enumerate(joints)}

    posture = f.get("reference_posture", dict)
    missing = [n for n in joint_index if n not in posture]
    if missing:
        raise ModelFileError(f"{data_file}: field 'reference_posture' lacks joint(s) {', '.join(missing)}")
    reference = np.radians([float(posture[j.name]) for j in joints])

    params, paths, babbling_max = _parse_muscles(f, data_file, joints, joint_index, bodies)
    spm = f.get("sensors_per_muscle", int)
    if spm < 3:
        raise ModelFileError(f"{data_file}: field 'sensors_per_muscle' must be at least 3, got {spm}")
    stiffness, neutral, damping = _parse_joint_elements(f, joints, joint_index, reference)
    sets = f.get("augmentation_sets", int) if "augmentation_sets" in raw else 1
    if sets < 1:
        raise ModelFileError(f"{data_file}: field 'augmentation_sets' must be at least 1, got {sets}")
    lengths = _lengths_over_range(joints, paths)
    return ModelSpec(
        name=data_file.stem,
        urdf=urdf,
        data_file=data_file,
        joints=tuple(joints),
        muscles=params,
        paths=tuple(paths),
        reference_posture=reference,
        sensors_per_muscle=spm,
        l_min=lengths.min(axis=0),
        l_max=lengths.max(axis=0),
        joint_stiffness=stiffness,
        joint_neutral=neutral,
        joint_damping=damping,
        babbling_max=np.array(babbling_max),
        augmentation_sets=sets,
    )


def _parse_muscles(f: _Fields, data_file: Path, joints: list, joint_index: dict[str, int], bodies) -> tuple:
    """The ``[[muscle]]`` entries with the ``[activation]`` and ``[hill]`` defaults: (params, paths,
    babbling_max)."""
    activation = f.table("activation")
    tau_act = activation.positive("tau_act")
    tau_deact = activation.positive("tau_deact")
    hill_defaults = f.table("hill")
    defaults = {key: hill_defaults.number(key) for key in _HILL_KEYS}

    entries = f.get("muscle", list)
    if not entries:
        raise ModelFileError(f"{data_file}: field 'muscle' has no entries")
    names, columns, paths = [], {k: [] for k in ("f_max", "l_ref", "v_ref", *_HILL_KEYS)}, []
    babbling_max = []
    limits = [(j.lower, j.upper) for j in joints]
    for k, entry in enumerate(entries):
        m = _Fields(data_file, entry, f"muscle[{k}]")
        name = m.get("name", str)
        m.where = f"muscle[{k}] ({name})"
        names.append(name)
        for key in ("f_max", "l_ref", "v_ref"):
            columns[key].append(m.positive(key))
        for key in _HILL_KEYS:
            columns[key].append(m.number(key) if key in entry else defaults[key])
        top = m.number("babbling_max") if "babbling_max" in entry else 1.0
        if not 0.0 < top <= 1.0:
            raise ModelFileError(f"{data_file}: field '{m.where}.babbling_max' must lie in (0, 1], got {top}")
        babbling_max.append(top)
        constant, crossings = _parse_path(m, bodies, joints, joint_index)
        # A rigid tendon in series: the muscle (contractile) length is the path length minus it.
        tendon = m.number("tendon_length") if "tendon_length" in entry else 0.0
        if tendon < 0:
            raise ModelFileError(f"{data_file}: field '{m.where}.tendon_length' must be >= 0, got {tendon}")
        paths.append(tabulate(constant - tendon, crossings, limits))
    if len(set(names)) != len(names):
        raise ModelFileError(f"{data_file}: muscle names repeat: {names}")

    params = MuscleParams(
        names=tuple(names),
        **{key: np.array(values, dtype=float) for key, values in columns.items()},
        tau_act=tau_act,
        tau_deact=tau_deact,
    )
    return params, paths, babbling_max


def _parse_joint_elements(f: _Fields, joints: list, joint_index: dict[str, int], reference: np.ndarray) -> tuple:
    """The optional ``[joint.<name>]`` passive elements: (stiffness, neutral, damping) per joint."""
    # Optional passive joint element per joint (capsule, ligaments): [joint.<name>] tables.
    joint_tables = f.get("joint", dict) if "joint" in f.data else {}
    unknown = [name for name in joint_tables if name not in joint_index]
    if unknown:
        raise ModelFileError(f"{f.file}: field 'joint' names unknown joint(s) {', '.join(unknown)}")
    stiffness, neutral, damping = np.zeros(len(joints)), reference.copy(), np.zeros(len(joints))
    for name, table in joint_tables.items():
        jf = f.table("joint").table(name)
        i = joint_index[name]
        stiffness[i] = jf.number("stiffness") if "stiffness" in table else 0.0
        neutral[i] = math.radians(jf.number("neutral")) if "neutral" in table else reference[i]
        damping[i] = jf.number("damping") if "damping" in table else 0.0
        if stiffness[i] < 0 or damping[i] < 0:
            raise ModelFileError(f"{f.file}: field 'joint.{name}' stiffness and damping must be >= 0")
    return stiffness, neutral, damping


def _lengths_over_range(joints: list, paths: list) -> np.ndarray:
    """Muscle lengths on a grid over every joint's range of motion (for the shortest and longest)."""
    axes = [np.linspace(j.lower, j.upper, 141) for j in joints]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(joints))
    return np.stack([p.length(grid) for p in paths], axis=-1)


class _Fields:
    """Typed access to one TOML table, with errors that name the file and the field."""

    def __init__(self, file: Path, table: Any, where: str = "") -> None:
        if not isinstance(table, dict):
            raise ModelFileError(f"{file}: field '{where}' must be a table")
        self.file, self.data, self.where = file, table, where

    def _name(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def get(self, key: str, kind: type) -> Any:
        if key not in self.data:
            raise ModelFileError(f"{self.file}: missing field '{self._name(key)}'")
        value = self.data[key]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
            raise ModelFileError(f"{self.file}: field '{self._name(key)}' must be {kind.__name__}, got {value!r}")
        return value

    def number(self, key: str) -> float:
        value = self.get(key, float)
        if not math.isfinite(value):
            raise ModelFileError(f"{self.file}: field '{self._name(key)}' must be finite, got {value}")
        return value

    def positive(self, key: str) -> float:
        value = self.number(key)
        if value <= 0:
            raise ModelFileError(f"{self.file}: field '{self._name(key)}' must be positive, got {value}")
        return value

    def table(self, key: str) -> _Fields:
        return _Fields(self.file, self.get(key, dict), self._name(key))


def _parse_urdf(urdf: Path) -> tuple[list[Joint], dict[str, str | None]]:
    """Revolute joints (about +-y, no rotation in their origin) and each body's parent joint."""
    try:
        root = ET.parse(urdf).getroot()
    except FileNotFoundError:
        raise ModelFileError(f"{urdf}: no such URDF file") from None
    except ET.ParseError as exc:
        raise ModelFileError(f"{urdf}: not valid XML ({exc})") from None
    links = [link.get("name") for link in root.findall("link")]
    joints, parent_joint = [], dict.fromkeys(links)
    for k, el in enumerate(root.findall("joint")):
        name = el.get("name") or f"joint[{k}]"
        if el.get("type") != "revolute":
            raise ModelFileError(f"{urdf}: joint '{name}' must be revolute, got {el.get('type')!r}")
        try:
            parent, child = el.find("parent").get("link"), el.find("child").get("link")
            origin_el = el.find("origin")
            xyz = [float(v) for v in (origin_el.get("xyz", "0 0 0") if origin_el is not None else "0 0 0").split()]
            rpy = [float(v) for v in (origin_el.get("rpy", "0 0 0") if origin_el is not None else "0 0 0").split()]
            axis = [float(v) for v in el.find("axis").get("xyz").split()]
            limit = el.find("limit")
            lower, upper = float(limit.get("lower")), float(limit.get("upper"))
        except (AttributeError, TypeError, ValueError):
            raise ModelFileError(f"{urdf}: joint '{name}' lacks parent, child, axis or limit") from None
        if any(abs(v) > 1e-12 for v in rpy):
            raise ModelFileError(f"{urdf}: joint '{name}' origin must have rpy 0 0 0 (planar model)")
        if abs(abs(axis[1]) - 1.0) > 1e-9 or abs(axis[0]) > 1e-9 or abs(axis[2]) > 1e-9:
            raise ModelFileError(f"{urdf}: joint '{name}' axis must be 0 1 0 or 0 -1 0, got {axis}")
        if not lower < upper:
            raise ModelFileError(f"{urdf}: joint '{name}' limit lower {lower} must be below upper {upper}")
        joints.append(Joint(name, parent, child, np.array(xyz), math.copysign(1.0, axis[1]), lower, upper))
        parent_joint[child] = name
    if not joints:
        raise ModelFileError(f"{urdf}: no joints")
    return joints, parent_joint


def _parse_path(
    m: _Fields, bodies: dict[str, str | None], joints: list[Joint], joint_index: dict[str, int]
) -> tuple[float, list[JointCrossing]]:
    """Split a muscle path into its constant same-body part and its joint crossings."""
    entries = m.get("path", list)
    points: list[tuple[str, np.ndarray]] = []
    wraps: dict[int, tuple[str, float, np.ndarray]] = {}  # wrap before point k
    for k, entry in enumerate(entries):
        e = _Fields(m.file, entry, f"{m.where}.path[{k}]")
        if "wrap" in entry:
            joint = e.get("wrap", str)
            if joint not in joint_index:
                raise ModelFileError(f"{m.file}: field '{e.where}.wrap' names unknown joint {joint!r}")
            side = e.get("side", str)
            if side not in _SIDES:
                raise ModelFileError(
                    f"{m.file}: field '{e.where}.side' must be one of {', '.join(_SIDES)}, got {side!r}"
                )
            wraps[len(points)] = (joint, e.positive("radius"), np.array(_SIDES[side]))
            continue
        body = e.get("body", str)
        if body not in bodies:
            raise ModelFileError(
                f"{m.file}: field '{e.where}.body' names unknown body {body!r} (bodies: {', '.join(bodies)})"
            )
        at = e.get("at", list)
        if len(at) != 3 or not all(isinstance(v, int | float) for v in at):
            raise ModelFileError(f"{m.file}: field '{e.where}.at' must be three numbers [x, y, z]")
        points.append((body, np.array(at, dtype=float)))
    if len(points) < 2:
        raise ModelFileError(f"{m.file}: field '{m.where}.path' needs an origin and an insertion")
    if 0 in wraps or len(points) in wraps:
        raise ModelFileError(f"{m.file}: field '{m.where}.path' cannot start or end with a wrap")

    constant, crossings = 0.0, []
    for k in range(1, len(points)):
        (b0, p0), (b1, p1) = points[k - 1], points[k]
        wrap = wraps.get(k)
        if b0 == b1:
            if wrap is not None:
                raise ModelFileError(f"{m.file}: field '{m.where}.path' wraps between points on one body")
            constant += float(np.linalg.norm(p1 - p0))
            continue
        if bodies.get(b1) is not None and joints[joint_index[bodies[b1]]].parent == b0:
            joint, parent_pt, child_pt = joint_index[bodies[b1]], p0, p1
        elif bodies.get(b0) is not None and joints[joint_index[bodies[b0]]].parent == b1:
            joint, parent_pt, child_pt = joint_index[bodies[b0]], p1, p0
        else:
            raise ModelFileError(f"{m.file}: field '{m.where}.path' segment {b0} -> {b1} must cross exactly one joint")
        j = joints[joint]
        radius = side = None
        if wrap is not None:
            if wrap[0] != j.name:
                raise ModelFileError(
                    f"{m.file}: field '{m.where}.path' wraps around {wrap[0]!r} on a segment crossing {j.name!r}"
                )
            _, radius, side = wrap
        crossings.append(JointCrossing(joint, parent_pt - j.origin, child_pt, j.axis_sign, radius, side))
    return constant, crossings
