"""Parse PartNet-Mobility `mobility.urdf`, `semantics.txt` and `meta.json` into typed dataclasses.

Host-only, offline. Only the URDF subset PartNet-Mobility uses is supported: links with mesh
`visual` / `collision` elements (each with an `origin`), and `revolute`, `continuous`,
`prismatic` and `fixed` joints with `origin`, `axis` and `limit`. Anything else raises
`URDFError` naming the file and element.

Conventions (URDF): a joint's `origin` is the child link frame in the parent link frame at q = 0;
`rpy` is roll-pitch-yaw about fixed axes, R = Rz(yaw) @ Ry(pitch) @ Rx(roll); the joint `axis` is
expressed in the child link frame (which is also the joint frame).
"""

from __future__ import annotations

import dataclasses
import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

MOVABLE_TYPES = ("revolute", "continuous", "prismatic")
JOINT_TYPES = MOVABLE_TYPES + ("fixed",)


class URDFError(ValueError):
    """A URDF (or its side files) cannot be used; the message names the file and the problem."""


@dataclasses.dataclass(frozen=True)
class Origin:
    """A rigid transform: `xyz` [3] metres, `rpy` [3] radians (URDF fixed-axis roll-pitch-yaw)."""

    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def rotation(self) -> np.ndarray:
        """Rotation matrix [3, 3] of `rpy` (R = Rz(y) Ry(p) Rx(r))."""
        return rpy_to_matrix(self.rpy)

    def matrix(self) -> np.ndarray:
        """Homogeneous transform [4, 4]."""
        t = np.eye(4)
        t[:3, :3] = self.rotation()
        t[:3, 3] = self.xyz
        return t

    def quat(self) -> np.ndarray:
        """Unit quaternion [4] (w, x, y, z, MuJoCo order) of the rotation."""
        return matrix_to_quat(self.rotation())


@dataclasses.dataclass(frozen=True)
class MeshRef:
    """One `visual` or `collision` element: a mesh file placed at `origin` in the link frame.

    Attributes:
      filename: path as written in the URDF, relative to the URDF's folder.
      origin: placement of the mesh in the link frame.
      scale: per-axis mesh scale [3] (URDF `mesh scale`, default 1).
      name: the element's `name` attribute (PartNet part label such as `door_frame-41`) or "".
    """

    filename: str
    origin: Origin
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    name: str = ""


@dataclasses.dataclass(frozen=True)
class Link:
    """A URDF link: its name and mesh elements (either list may be empty for helper links)."""

    name: str
    visuals: tuple[MeshRef, ...]
    collisions: tuple[MeshRef, ...]


@dataclasses.dataclass(frozen=True)
class Joint:
    """A URDF joint.

    Attributes:
      name, type: `type` in JOINT_TYPES.
      parent, child: link names.
      origin: child frame in the parent frame at q = 0.
      axis: unit axis [3] in the child (joint) frame; (1, 0, 0) when absent.
      lower, upper: limits (rad or m); None when the URDF gives none (continuous joints).
    """

    name: str
    type: str
    parent: str
    child: str
    origin: Origin
    axis: tuple[float, float, float]
    lower: float | None
    upper: float | None

    @property
    def movable(self) -> bool:
        """True for revolute, continuous and prismatic joints."""
        return self.type in MOVABLE_TYPES


@dataclasses.dataclass(frozen=True)
class Robot:
    """A parsed URDF: links in file order, joints in file order, and the root link name."""

    name: str
    links: tuple[Link, ...]
    joints: tuple[Joint, ...]
    root: str
    path: str

    def link(self, name: str) -> Link:
        """The link called `name` (KeyError if absent)."""
        for link in self.links:
            if link.name == name:
                return link
        raise KeyError(name)

    def children(self, link_name: str) -> list[Joint]:
        """Joints whose parent is `link_name`, in file order."""
        return [j for j in self.joints if j.parent == link_name]

    def movable_joints(self) -> list[Joint]:
        """Revolute / continuous / prismatic joints in file order."""
        return [j for j in self.joints if j.movable]

    def parent_joint(self, link_name: str) -> Joint | None:
        """The joint whose child is `link_name` (None for the root)."""
        for j in self.joints:
            if j.child == link_name:
                return j
        return None


def rpy_to_matrix(rpy) -> np.ndarray:
    """Rotation [3, 3] for URDF roll-pitch-yaw `rpy` [3]: Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternion [4] (w, x, y, z) of rotation matrix `m` [3, 3], with w >= 0."""
    m = np.asarray(m, dtype=float)
    tr = np.trace(m)
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def _floats(text: str | None, n: int, default, where: str) -> tuple[float, ...]:
    if text is None:
        return tuple(default)
    try:
        vals = tuple(float(v) for v in text.split())
    except ValueError as e:
        raise URDFError(f"{where}: cannot read numbers from {text!r}") from e
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise URDFError(f"{where}: expected {n} finite numbers, got {text!r}")
    return vals


def _origin(elem, where: str) -> Origin:
    o = elem.find("origin")
    if o is None:
        return Origin()
    return Origin(
        xyz=_floats(o.get("xyz"), 3, (0, 0, 0), where + " origin xyz"),
        rpy=_floats(o.get("rpy"), 3, (0, 0, 0), where + " origin rpy"),
    )


def _mesh_refs(link_elem, tag: str, where: str) -> tuple[MeshRef, ...]:
    refs = []
    for i, e in enumerate(link_elem.findall(tag)):
        w = f"{where} {tag}[{i}]"
        geom = e.find("geometry")
        if geom is None or len(geom) != 1:
            raise URDFError(f"{w}: needs exactly one geometry child")
        mesh = geom.find("mesh")
        if mesh is None:
            raise URDFError(f"{w}: only mesh geometry is supported, got <{geom[0].tag}>")
        fn = mesh.get("filename")
        if not fn:
            raise URDFError(f"{w}: mesh without filename")
        scale = _floats(mesh.get("scale"), 3, (1, 1, 1), w + " mesh scale")
        refs.append(MeshRef(fn, _origin(e, w), scale, e.get("name", "")))
    return tuple(refs)


def parse_urdf(path: str | Path) -> Robot:
    """Parse a URDF file into a `Robot`, checking the link tree.

    Args:
      path: the `mobility.urdf` file.
    Returns:
      `Robot` with links/joints in file order and the unique root link.
    Raises:
      URDFError: unreadable XML, unknown joint type, missing parent/child, a link with two
        parents, more than one root, a cycle, or a revolute/prismatic joint without limits.
      FileNotFoundError: `path` does not exist.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"URDF not found: {path}")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise URDFError(f"{path}: malformed XML ({e}); fix or re-export the URDF") from e
    if root.tag != "robot":
        raise URDFError(f"{path}: root element is <{root.tag}>, expected <robot>")

    links, names = [], set()
    for e in root.findall("link"):
        name = e.get("name")
        if not name:
            raise URDFError(f"{path}: a <link> has no name")
        if name in names:
            raise URDFError(f"{path}: duplicate link name {name!r}")
        names.add(name)
        where = f"{path} link {name!r}"
        links.append(Link(name, _mesh_refs(e, "visual", where), _mesh_refs(e, "collision", where)))

    joints, jnames, children = [], set(), set()
    for e in root.findall("joint"):
        name, jtype = e.get("name"), e.get("type")
        where = f"{path} joint {name!r}"
        if not name:
            raise URDFError(f"{path}: a <joint> has no name")
        if name in jnames:
            raise URDFError(f"{path}: duplicate joint name {name!r}")
        jnames.add(name)
        if jtype not in JOINT_TYPES:
            raise URDFError(f"{where}: unsupported joint type {jtype!r} (supported: {JOINT_TYPES})")
        pe, ce = e.find("parent"), e.find("child")
        if pe is None or ce is None or not pe.get("link") or not ce.get("link"):
            raise URDFError(f"{where}: needs <parent link=...> and <child link=...>")
        parent, child = pe.get("link"), ce.get("link")
        for ln in (parent, child):
            if ln not in names:
                raise URDFError(f"{where}: refers to unknown link {ln!r}")
        if child in children:
            raise URDFError(f"{where}: link {child!r} has two parent joints")
        children.add(child)
        axis = _floats(
            e.find("axis").get("xyz") if e.find("axis") is not None else None,
            3,
            (1, 0, 0),
            where + " axis",
        )
        norm = math.sqrt(sum(a * a for a in axis))
        if jtype in MOVABLE_TYPES and norm < 1e-9:
            raise URDFError(f"{where}: zero-length axis")
        if norm > 1e-9:
            axis = tuple(a / norm for a in axis)
        lower = upper = None
        lim = e.find("limit")
        if lim is not None and lim.get("lower") is not None and lim.get("upper") is not None:
            lower = _floats(lim.get("lower"), 1, (0,), where + " limit lower")[0]
            upper = _floats(lim.get("upper"), 1, (0,), where + " limit upper")[0]
        if jtype in ("revolute", "prismatic"):
            if lower is None:
                raise URDFError(
                    f"{where}: {jtype} joint without <limit lower upper>; add limits to the URDF "
                    "(only continuous joints may be unbounded)"
                )
            if not upper > lower:
                raise URDFError(f"{where}: limit upper {upper} <= lower {lower}")
        joints.append(Joint(name, jtype, parent, child, _origin(e, where), axis, lower, upper))

    roots = [ln.name for ln in links if ln.name not in children]
    if len(roots) != 1:
        raise URDFError(f"{path}: expected one root link, found {roots}")
    # Every link must be reachable from the root (guards against cycles).
    seen, stack = set(), [roots[0]]
    while stack:
        cur = stack.pop()
        seen.add(cur)
        stack.extend(j.child for j in joints if j.parent == cur and j.child not in seen)
    if seen != names:
        raise URDFError(
            f"{path}: links not reachable from root {roots[0]!r}: {sorted(names - seen)}"
        )
    return Robot(root.get("name", ""), tuple(links), tuple(joints), roots[0], str(path))


def parse_semantics(path: str | Path) -> dict[str, tuple[str, str]]:
    """Read `semantics.txt` lines `link_k <joint kind> <part label>`.

    Returns:
      {link name: (joint kind, part label)}, e.g. {"link_0": ("hinge", "door")}; {} if absent.
    """
    path = Path(path)
    if not path.is_file():
        return {}
    out = {}
    for i, line in enumerate(path.read_text().splitlines()):
        parts = line.split()
        if not parts:
            continue
        if len(parts) < 3:
            raise URDFError(f"{path} line {i + 1}: expected 'link kind label', got {line!r}")
        out[parts[0]] = (parts[1], " ".join(parts[2:]))
    return out


def read_category(path: str | Path) -> str:
    """`model_cat` of `meta.json` ("" if the file is absent)."""
    path = Path(path)
    if not path.is_file():
        return ""
    try:
        return str(json.loads(path.read_text()).get("model_cat", ""))
    except json.JSONDecodeError as e:
        raise URDFError(f"{path}: malformed JSON ({e})") from e


def link_world_poses(robot: Robot, qpos: dict[str, float] | None = None) -> dict[str, np.ndarray]:
    """Forward kinematics of the URDF with the root fixed at the identity.

    Args:
      robot: parsed URDF.
      qpos: {joint name: value} for movable joints (missing -> 0).
    Returns:
      {link name: homogeneous world transform [4, 4]}.
    """
    qpos = qpos or {}
    out = {robot.root: np.eye(4)}
    stack = [robot.root]
    while stack:
        cur = stack.pop()
        for j in robot.children(cur):
            t = out[cur] @ j.origin.matrix()
            q = float(qpos.get(j.name, 0.0))
            if j.type in ("revolute", "continuous"):
                m = np.eye(4)
                m[:3, :3] = _axis_angle(np.array(j.axis), q)
                t = t @ m
            elif j.type == "prismatic":
                m = np.eye(4)
                m[:3, 3] = np.array(j.axis) * q
                t = t @ m
            out[j.child] = t
            stack.append(j.child)
    return out


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)
