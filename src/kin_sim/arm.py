"""Planar serial arm descriptions and analytic kinematics (pure numpy, no ROS, no PyBullet).

An arm is d revolute joints about z with link lengths L, joint limits [lo_i, hi_i]; its task
space is the end-effector position (x, y) in the base frame. Descriptions live in YAML under
configs/arms/ and accept angles as numbers or as expressions of pi ("-pi/2", "0.25*pi").
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kin_common.errors import ConfigError
from kin_common.validate import load_yaml

TASK_DIM = 2  # planar arms: the end effector is (x, y); z is always 0

_PI_EXPR = re.compile(r"^\s*([+-])?\s*(\d+(?:\.\d*)?|\.\d+)?\s*\*?\s*pi\s*(?:/\s*(\d+(?:\.\d*)?))?\s*$")
_ARM_KEYS = {"name", "links", "joint_limits", "joint_names", "base_frame", "home", "link_radius"}


def parse_angle(value: object, key: str) -> float:
    """A float from a number or a pi expression such as '-pi/2' or '0.5*pi'."""
    if isinstance(value, bool):
        raise ConfigError(key, value, "a number or an expression like 'pi/2', '-0.5*pi'")
    if isinstance(value, int | float):
        out = float(value)
    elif isinstance(value, str):
        m = _PI_EXPR.match(value)
        if m is None:
            try:
                out = float(value)
            except ValueError:
                raise ConfigError(key, value, "a number or an expression like 'pi/2', '-0.5*pi'") from None
        else:
            sign = -1.0 if m.group(1) == "-" else 1.0
            coef = float(m.group(2)) if m.group(2) else 1.0
            div = float(m.group(3)) if m.group(3) else 1.0
            out = sign * coef * math.pi / div
    else:
        raise ConfigError(key, value, "a number or an expression like 'pi/2', '-0.5*pi'")
    if not math.isfinite(out):
        raise ConfigError(key, value, "a finite angle")
    return out


@dataclass(frozen=True)
class Arm:
    """A planar arm. Immutable; arrays are read-only copies."""

    name: str
    links: np.ndarray  # (d,) link lengths, m
    limits: np.ndarray  # (d, 2) [lo, hi] per joint, rad
    joint_names: tuple[str, ...]
    base_frame: str = "base"
    home: np.ndarray = field(default=None)  # (d,) start posture for goal babbling
    link_radius: float = 0.02

    def __post_init__(self) -> None:
        links = np.array(self.links, dtype=float).reshape(-1)
        limits = np.array(self.limits, dtype=float)
        d = links.size
        if d < 1:
            raise ConfigError("links", self.links.tolist() if hasattr(self.links, "tolist") else self.links, "at least one positive link length")
        if not np.all(np.isfinite(links)) or np.any(links <= 0):
            raise ConfigError("links", links.tolist(), "positive, finite lengths in metres")
        if limits.shape != (d, 2):
            raise ConfigError("joint_limits", limits.tolist(), f"{d} pairs [lo, hi], one per link")
        if not np.all(np.isfinite(limits)) or np.any(limits[:, 0] >= limits[:, 1]):
            raise ConfigError("joint_limits", limits.tolist(), "finite pairs with lo < hi")
        names = tuple(self.joint_names) if self.joint_names else tuple(f"joint{i}" for i in range(d))
        if len(names) != d or len(set(names)) != d:
            raise ConfigError("joint_names", list(names), f"{d} distinct names")
        home = limits.mean(axis=1) if self.home is None else np.array(self.home, dtype=float).reshape(-1)
        if home.shape != (d,) or np.any(home < limits[:, 0]) or np.any(home > limits[:, 1]):
            raise ConfigError("home", home.tolist(), f"{d} angles inside the joint limits")
        if not (0 < self.link_radius < 1):
            raise ConfigError("link_radius", self.link_radius, "a radius in (0, 1) m")
        for arr in (links, limits, home):
            arr.setflags(write=False)
        object.__setattr__(self, "links", links)
        object.__setattr__(self, "limits", limits)
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "home", home)

    @property
    def dof(self) -> int:
        return int(self.links.size)

    @property
    def lower(self) -> np.ndarray:
        return self.limits[:, 0]

    @property
    def upper(self) -> np.ndarray:
        return self.limits[:, 1]

    @property
    def reach(self) -> float:
        return float(self.links.sum())

    def clip(self, q: np.ndarray) -> np.ndarray:
        return np.clip(q, self.lower, self.upper)

    def fk(self, q: np.ndarray) -> np.ndarray:
        """End-effector (x, y) for one command (d,) or a batch (n, d)."""
        q = np.asarray(q, dtype=float)
        a = np.cumsum(q, axis=-1)
        return np.stack([np.cos(a) @ self.links, np.sin(a) @ self.links], axis=-1)

    def joint_positions(self, q: np.ndarray) -> np.ndarray:
        """Positions of the base, every joint and the end effector: (..., d+1, 2)."""
        q = np.asarray(q, dtype=float)
        a = np.cumsum(q, axis=-1)
        steps = np.stack([np.cos(a), np.sin(a)], axis=-1) * self.links[:, None]
        pts = np.cumsum(steps, axis=-2)
        zero = np.zeros(pts.shape[:-2] + (1, 2))
        return np.concatenate([zero, pts], axis=-2)

    def sample_q(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(self.lower, self.upper, size=(n, self.dof))

    def task_bounds(self, samples: int = 20000, seed: int = 0) -> np.ndarray:
        """Axis-aligned (2, 2) [[xmin, xmax], [ymin, ymax]] box around the reachable set.

        Estimated from a dense deterministic sample of the joint space plus the joint-limit
        corners, padded by 2% of the reach; used when a config gives no goal bounds.
        """
        rng = np.random.default_rng(seed)
        q = self.sample_q(rng, samples)
        corners = np.array(np.meshgrid(*self.limits, indexing="ij")).reshape(self.dof, -1).T
        x = self.fk(np.vstack([q, corners]))
        pad = 0.02 * self.reach
        return np.stack([x.min(axis=0) - pad, x.max(axis=0) + pad], axis=1)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "links": self.links.tolist(),
            "joint_limits": self.limits.tolist(),
            "joint_names": list(self.joint_names),
            "base_frame": self.base_frame,
            "home": self.home.tolist(),
            "link_radius": self.link_radius,
        }


def arm_from_dict(data: dict, source: str | None = None) -> Arm:
    if not isinstance(data, dict):
        raise ConfigError("<arm>", data, "a mapping with keys " + ", ".join(sorted(_ARM_KEYS)), source)
    unknown = set(data) - _ARM_KEYS
    if unknown:
        k = sorted(unknown)[0]
        raise ConfigError(k, data[k], "one of the keys " + ", ".join(sorted(_ARM_KEYS)), source)
    for key in ("name", "links", "joint_limits"):
        if key not in data:
            raise ConfigError(key, None, "a required key of an arm description", source)
    links = data["links"]
    if not isinstance(links, list) or not links:
        raise ConfigError("links", links, "a non-empty list of link lengths (m)", source)
    try:
        link_vals = [parse_angle(v, f"links[{i}]") for i, v in enumerate(links)]
        lims = data["joint_limits"]
        if not isinstance(lims, list) or not all(isinstance(p, list) and len(p) == 2 for p in lims):
            raise ConfigError("joint_limits", lims, "a list of [lo, hi] pairs", source)
        lim_vals = [[parse_angle(lo, f"joint_limits[{i}][0]"), parse_angle(hi, f"joint_limits[{i}][1]")] for i, (lo, hi) in enumerate(lims)]
        home = data.get("home")
        if home is not None:
            if not isinstance(home, list):
                raise ConfigError("home", home, "a list of joint angles", source)
            home = [parse_angle(v, f"home[{i}]") for i, v in enumerate(home)]
        name = data["name"]
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", name):
            raise ConfigError("name", name, "an identifier (letters, digits, underscore)", source)
        base = data.get("base_frame", "base")
        if not isinstance(base, str) or not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", base):
            raise ConfigError("base_frame", base, "a frame name (letters, digits, underscore)", source)
        return Arm(
            name=name,
            links=np.array(link_vals),
            limits=np.array(lim_vals),
            joint_names=tuple(data.get("joint_names") or ()),
            base_frame=base,
            home=None if home is None else np.array(home),
            link_radius=float(data.get("link_radius", 0.02)),
        )
    except ConfigError as e:
        if e.source is None and source is not None:
            raise ConfigError(e.key, e.value, e.allowed, source) from None
        raise


def load_arm(path: str | Path) -> Arm:
    """Load and validate an arm description from YAML."""
    data, p = load_yaml(path, "arm", "arm YAML file (see configs/arms/)")
    return arm_from_dict(data, source=str(p))
