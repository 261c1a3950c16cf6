"""Write a MuJoCo MJCF (`object.xml`) for one converted PartNet-Mobility object.

Output layout (paths relative to the XML, so `mujoco.MjModel.from_xml_path` loads it
standalone):

    object.xml
    meshes/<link>_vis<k>.obj     visual mesh per (link, material), with texcoords if textured
    meshes/<link>_hull<k>.obj    convex collision hull, <= 64 vertices
    textures/tex<k>.png          textures (JPG sources converted to PNG)

Model (object at scale 1, MuJoCo world z-up, no free joint):
- body `base` at the origin; every URDF link becomes a body with the link's name, placed by its
  parent joint's origin (so body frame == URDF link frame);
- every movable URDF joint becomes a joint with the same name: `hinge` (revolute, continuous) or
  `slide` (prismatic), axis in the body frame, `range` = URDF limits (continuous: +-pi),
  `damping`, `frictionloss`, `armature` from `MjcfConfig`;
- visual geoms: `<link>_vis<k>`, group 2, contype/conaffinity 0, density 0, with material;
- collision geoms: `<link>_hull<k>`, type mesh, group 3, contype/conaffinity 0 (the sim core adds
  explicit contact pairs), density 0;
- each body has an explicit `inertial` from its hulls, at least `min_mass` (mass model in
  `body_inertial`: PartNet parts are hollow shells, so a hull weighs the lesser of a solid of
  `density` and a shell of `areal_density`).
"""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import trimesh

from crayon_jax.assets import meshes as _meshes
from crayon_jax.assets import urdf as _urdf


@dataclasses.dataclass(frozen=True)
class MjcfConfig:
    """MJCF physical settings (PROTOCOL.md section 1 defaults).

    Attributes:
      damping: joint damping (N*m*s/rad or N*s/m).
      frictionloss: joint dry friction (N*m or N).
      armature: joint armature (kg*m^2 or kg), for numerical stability.
      density: solid density (kg/m^3) of a hull, an upper bound for small solid parts.
      areal_density: shell mass per unit area (kg/m^2) of a hull's faces, counted once for the
        two sides of a thin panel (hull area / 2); 10 kg/m^2 is ~1.5 cm of wood or ~1.3 mm steel.
      min_mass: minimum body mass (kg); bodies with no hulls get this mass.
      min_inertia_radius: minimum radius of gyration (m) used to floor principal inertias.
      continuous_range: limits given to unbounded (continuous) joints.
      max_textures, max_materials: renderer caps per object (`plan_materials` gives the rule).
    """

    damping: float = 10.0
    frictionloss: float = 4.0
    armature: float = 0.01
    density: float = 500.0
    areal_density: float = 10.0
    min_mass: float = 0.05
    min_inertia_radius: float = 0.02
    continuous_range: tuple[float, float] = (-math.pi, math.pi)
    max_textures: int = 500
    max_materials: int = 900


# MuJoCo's renderer holds at most 1000 textures and 1000 materials (mjMAXTEXTURE and
# mjMAXMATERIAL in mjrender.h); a model above either fails to render. The caps above leave the
# scene room (the hand adds 2 materials), and keep textures well under the materials so that
# the colours of dropped textures still fit (KitchenPot 100038: 906 distinct images, 500 kept,
# 757 materials in all).


@dataclasses.dataclass(frozen=True)
class MaterialPlan:
    """The material of every visual mesh (``plan_materials``).

    Attributes:
      of: ``{(link, k): (material name, rgba [4], texture source path or None)}``.
      notes: what the cap rule changed (empty when the object was under the caps).
    """

    of: dict
    notes: tuple[str, ...] = ()


def _image_stats(src: str) -> tuple[str, np.ndarray]:
    """(content key, mean RGB in [0, 1]) of an image file."""
    import hashlib

    from PIL import Image  # lazy, as in _save_png

    try:
        with Image.open(src) as im:
            px = np.asarray(im.convert("RGB"))
    except OSError as e:
        raise _meshes.MeshError(f"cannot read texture {src}: {e}") from e
    key = hashlib.sha1(np.ascontiguousarray(px).tobytes() + str(px.shape).encode()).hexdigest()
    return key, px.reshape(-1, 3).mean(0) / 255.0


def _area(vm: _meshes.VisualMesh) -> float:
    t = np.asarray(vm.vertices)[np.asarray(vm.faces)]
    return float(np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum() / 2)


def plan_materials(link_visuals: dict[str, list[_meshes.VisualMesh]],
                   max_textures: int = MjcfConfig.max_textures,
                   max_materials: int = MjcfConfig.max_materials) -> MaterialPlan:
    """One material per visual mesh, within the renderer's limits (the rule, in order):

    1. Under both caps (distinct texture files <= ``max_textures``, visual meshes <=
       ``max_materials``): every visual mesh keeps its own material ``<link>_vis<k>_mat``
       (the converter's output is unchanged).
    2. Otherwise textures with the same pixels are one texture, and if more than
       ``max_textures`` remain, those covering the largest visual surface area are kept;
       a mesh whose texture is dropped gets no texture and its material colour times the
       texture's mean colour. Materials with the same (rgba, texture) are then one material
       (``mat<i>``).
    3. If still more than ``max_materials`` remain, the object cannot render: MeshError.

    Raises:
      MeshError: rule 3, or an unreadable texture.
    """
    items = [((ln, k), vm) for ln, vms in link_visuals.items() for k, vm in enumerate(vms)]
    srcs = list(dict.fromkeys(vm.material.texture for _, vm in items
                              if vm.material.texture is not None))
    if len(srcs) <= max_textures and len(items) <= max_materials:
        return MaterialPlan({key: (f"{key[0]}_vis{key[1]}_mat", vm.material.rgba,
                                   vm.material.texture) for key, vm in items})
    stats = {src: _image_stats(src) for src in srcs}
    first = {}  # content key -> first source with it
    for src in srcs:
        first.setdefault(stats[src][0], src)
    area: dict[str, float] = {}
    for _, vm in items:
        if vm.material.texture is not None:
            c = stats[vm.material.texture][0]
            area[c] = area.get(c, 0.0) + _area(vm)
    order = sorted(first, key=lambda c: -area.get(c, 0.0))  # stable: first use on ties
    kept = set(order[:max_textures])
    names: dict = {}
    of = {}
    for key, vm in items:
        rgba, tex = tuple(float(v) for v in vm.material.rgba), None
        if vm.material.texture is not None:
            c, mean = stats[vm.material.texture]
            if c in kept:
                tex = first[c]
            else:
                rgba = tuple(float(v) for v in np.r_[np.asarray(rgba[:3]) * mean, rgba[3]])
        mkey = (tuple(round(v, 6) for v in rgba), tex)
        name = names.setdefault(mkey, f"mat{len(names)}")
        of[key] = (name, rgba, tex)
    notes = [f"{len(srcs)} texture files, {len(first)} distinct images; {len(items)} visual "
             f"meshes share {len(names)} materials (renderer cap rule, mjcf.plan_materials)"]
    if len(first) > max_textures:
        notes.append(f"kept the {max_textures} textures covering the largest area; "
                     f"{len(first) - max_textures} smaller ones became their mean colour")
    if len(names) > max_materials:
        raise _meshes.MeshError(
            f"{len(names)} distinct materials after merging (renderer cap {max_materials}; "
            "MuJoCo renders at most 1000): the object cannot render; simplify its materials")
    return MaterialPlan(of, tuple(notes))


def _fmt(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in np.ravel(values))


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray | None = None):
    """Write a triangle mesh as OBJ (`v`, optional `vt`, `f`), vertex/texcoord indices shared."""
    lines = ["# generated by crayon_jax.assets"]
    lines += [f"v {x:.7g} {y:.7g} {z:.7g}" for x, y, z in vertices]
    f = np.asarray(faces) + 1
    if uv is not None:
        lines += [f"vt {u:.7g} {v:.7g}" for u, v in uv]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in f]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


def body_inertial(hulls: list[trimesh.Trimesh], cfg: MjcfConfig):
    """Mass properties of a body from its convex hulls.

    Each hull weighs min(density * volume, areal_density * area / 2): PartNet meshes are the
    surfaces of hollow objects (a suitcase lid, a cabinet body), and a solid fill at any
    plausible density makes them 10-100x too heavy for damping 10 to settle and a gripper to
    move. The hull's solid inertia tensor is scaled to that mass.

    Returns:
      (mass, com [3], inertia [3, 3] about the com in the body frame); bodies without hulls get
      `min_mass` at the origin, all get principal inertias >= mass * min_inertia_radius**2.
    """
    mass, com, inertia = 0.0, np.zeros(3), np.zeros((3, 3))
    if hulls:
        ms = [min(cfg.density * h.volume, cfg.areal_density * h.area / 2) for h in hulls]
        cs = [np.asarray(h.center_mass) for h in hulls]
        mass = float(sum(ms))
        com = sum(m * c for m, c in zip(ms, cs, strict=False)) / mass
        for h, m, c in zip(hulls, ms, cs, strict=True):
            # trimesh's moment_inertia is about the hull's centre of mass at density 1.
            i_c = np.asarray(h.moment_inertia) * (m / h.volume)
            d = c - com
            inertia += i_c + m * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
    if mass < cfg.min_mass:
        inertia *= cfg.min_mass / mass if mass > 0 else 0.0
        mass = cfg.min_mass
    inertia = 0.5 * (inertia + inertia.T) + np.eye(3) * mass * cfg.min_inertia_radius**2
    return mass, com, inertia


def joint_range(joint: _urdf.Joint, cfg: MjcfConfig) -> tuple[float, float]:
    """MuJoCo range of a movable joint: the URDF limits, or `continuous_range` if unbounded."""
    if joint.type == "continuous" or joint.lower is None:
        return cfg.continuous_range
    return float(joint.lower), float(joint.upper)


def build_mjcf(
    robot: _urdf.Robot,
    link_visuals: dict[str, list[_meshes.VisualMesh]],
    link_hulls: dict[str, list[trimesh.Trimesh]],
    out_dir: str | Path,
    cfg: MjcfConfig = MjcfConfig(),
    model_name: str = "object",
    notes: list[str] | None = None,
) -> Path:
    """Write `object.xml`, `meshes/` and `textures/` for one object into `out_dir`.

    Args:
      robot: parsed URDF.
      link_visuals: {link name: visual meshes in the link frame}.
      link_hulls: {link name: convex hulls in the link frame}.
      out_dir: existing, empty folder.
      cfg: physical settings (and the renderer caps, `plan_materials`).
      model_name: MJCF model name.
      notes: if given, what the material cap rule changed is appended to it.
    Returns:
      path of the written `object.xml`.
    Raises:
      MeshError: the object cannot be made to render (`plan_materials`).
    """
    out_dir = Path(out_dir)
    (out_dir / "meshes").mkdir(parents=True, exist_ok=True)
    root = ET.Element("mujoco", model=model_name)
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    asset = ET.SubElement(root, "asset")
    world = ET.SubElement(root, "worldbody")

    textures: dict[str, str] = {}
    plan = plan_materials(link_visuals, cfg.max_textures, cfg.max_materials)
    if notes is not None:
        notes.extend(plan.notes)
    written: set[str] = set()

    def texture_name(src: str) -> str:
        if src not in textures:
            name = f"tex{len(textures)}"
            (out_dir / "textures").mkdir(exist_ok=True)
            _save_png(src, out_dir / "textures" / f"{name}.png")
            ET.SubElement(asset, "texture", name=name, type="2d", file=f"textures/{name}.png")
            textures[src] = name
        return textures[src]

    def add_body(parent_elem, link_name: str, joint: _urdf.Joint | None):
        attrs = {"name": link_name}
        if joint is not None:
            attrs["pos"] = _fmt(joint.origin.xyz)
            attrs["quat"] = _fmt(joint.origin.quat())
        body = ET.SubElement(parent_elem, "body", attrs)
        hulls = link_hulls.get(link_name, [])
        mass, com, inertia = body_inertial(hulls, cfg)
        ET.SubElement(
            body,
            "inertial",
            pos=_fmt(com),
            mass=f"{mass:.9g}",
            fullinertia=_fmt(
                [
                    inertia[0, 0],
                    inertia[1, 1],
                    inertia[2, 2],
                    inertia[0, 1],
                    inertia[0, 2],
                    inertia[1, 2],
                ]
            ),
        )
        if joint is not None and joint.movable:
            lo, hi = joint_range(joint, cfg)
            ET.SubElement(
                body,
                "joint",
                name=joint.name,
                type="slide" if joint.type == "prismatic" else "hinge",
                pos="0 0 0",
                axis=_fmt(joint.axis),
                range=_fmt([lo, hi]),
                limited="true",
                damping=f"{cfg.damping:g}",
                frictionloss=f"{cfg.frictionloss:g}",
                armature=f"{cfg.armature:g}",
            )
        for k, vm in enumerate(link_visuals.get(link_name, [])):
            name = f"{link_name}_vis{k}"
            write_obj(out_dir / "meshes" / f"{name}.obj", vm.vertices, vm.faces, vm.uv)
            ET.SubElement(asset, "mesh", name=name, file=f"meshes/{name}.obj", inertia="shell")
            mat_name, rgba, tex = plan.of[(link_name, k)]
            if mat_name not in written:
                written.add(mat_name)
                mat = {"name": mat_name, "rgba": _fmt(rgba), "specular": "0.2"}
                if tex is not None:
                    mat["texture"] = texture_name(tex)
                ET.SubElement(asset, "material", mat)
            ET.SubElement(
                body,
                "geom",
                name=name,
                type="mesh",
                mesh=name,
                material=mat_name,
                group="2",
                contype="0",
                conaffinity="0",
                density="0",
            )
        for k, h in enumerate(hulls):
            name = f"{link_name}_hull{k}"
            write_obj(
                out_dir / "meshes" / f"{name}.obj", np.asarray(h.vertices), np.asarray(h.faces)
            )
            ET.SubElement(asset, "mesh", name=name, file=f"meshes/{name}.obj", maxhullvert="64")
            ET.SubElement(
                body,
                "geom",
                name=name,
                type="mesh",
                mesh=name,
                group="3",
                contype="0",
                conaffinity="0",
                density="0",
                rgba="0.9 0.4 0.2 0.5",
            )
        for child_joint in robot.children(link_name):
            add_body(body, child_joint.child, child_joint)

    if robot.root == "base":
        add_body(world, robot.root, None)
    else:  # keep the contract: the fixed root body is always called `base`
        base = ET.SubElement(world, "body", name="base")
        ET.SubElement(
            base,
            "inertial",
            pos="0 0 0",
            mass=f"{cfg.min_mass:g}",
            diaginertia=_fmt([cfg.min_mass * cfg.min_inertia_radius**2] * 3),
        )
        add_body(base, robot.root, None)
    if not len(asset):
        root.remove(asset)
    ET.indent(root)
    xml_path = out_dir / "object.xml"
    ET.ElementTree(root).write(xml_path, encoding="unicode")
    return xml_path


def _save_png(src: str, dst: Path) -> None:
    """Convert an image file (JPG/PNG/...) to RGB PNG.

    Uses Pillow, which trimesh already depends on for textures (the one import outside
    numpy/trimesh/mujoco here, as MuJoCo cannot read JPG).
    """
    from PIL import Image  # lazy

    try:
        with Image.open(src) as im:
            im.convert("RGB").save(dst, format="PNG")
    except OSError as e:
        raise _meshes.MeshError(f"cannot read texture {src}: {e}") from e
