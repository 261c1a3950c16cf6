"""Manifest schema of converted objects, and its reader.

`<out_root>/manifest.json` (rebuilt from the per-object records after every finished object):

    {
      "schema_version": 1,
      "dataset_root": str,                  # as given to the converter
      "updated": str,                       # ISO time, UTC
      "config": {...},                      # ConvertConfig as a dict (hull, mjcf, stability)
      "counts": {"ok": int, "unstable": int, "skipped": int},
      "objects": {object_id: record, ...}   # sorted by id
    }

`<out_root>/<object_id>/record.json` holds one record (the unit of resumption):

    id              str     PartNet-Mobility object id (folder name)
    category        str     meta.json `model_cat`
    status          str     "ok" | "unstable" (converted, failed the stability check) | "skipped"
    skip_reason     str|None  why it was skipped (exception type and message), else None
    xml_path        str|None  "<id>/object.xml", relative to the manifest's folder
    front_axis      [3]     object front in the object (base) frame: [-1, 0, 0] (verified, see
                            mjcf_assets/README.md)
    scale           float   1.0 (the sim core applies its own scale s)
    joints          list    movable joints in URDF order, each
                            {name, type ("revolute"|"continuous"|"prismatic"),
                             mj_type ("hinge"|"slide"), axis [3] (child body frame),
                             axis_world [3] and anchor_world [3] (world frame at qpos 0),
                             range [lo, hi], child_link, parent_link,
                             semantic {"kind", "label"} from semantics.txt (or null)}
    links           list    body names = URDF link names, in tree order
    hulls_per_link  {link: int}
    hull_vertices   {link: [int, ...]}  vertex count of each hull
    n_hulls         int     total collision hulls
    max_hull_vertices int
    n_visual_geoms  int;  n_visual_faces int;  n_textures int
    bbox            {"min": [3], "max": [3]}  world frame, qpos 0, from the visual meshes
    hull_method     str
    decomposition_cache_hits int;  decomposition_links int
    conversion_time_s float   wall time of this object's conversion (incl. stability check)
    stability       dict|None  crayon_jax.assets.stability.check_stability output
    warnings        [str]
    mjx_cost        null   placeholder, filled by the sim core with `update_record(out_root, id,
                           mjx_cost={"compile_s", "step_s", "device", "n_pairs", ...})`
"""

from __future__ import annotations

import datetime
import json
from pathlib import Path

from crayon_jax import fileio

SCHEMA_VERSION = 1
STATUSES = ("ok", "unstable", "skipped")
FRONT_AXIS = [-1.0, 0.0, 0.0]
RECORD_FIELDS = (
    "id",
    "category",
    "status",
    "skip_reason",
    "xml_path",
    "front_axis",
    "scale",
    "joints",
    "links",
    "hulls_per_link",
    "hull_vertices",
    "n_hulls",
    "max_hull_vertices",
    "n_visual_geoms",
    "n_visual_faces",
    "n_textures",
    "bbox",
    "hull_method",
    "decomposition_cache_hits",
    "decomposition_links",
    "conversion_time_s",
    "stability",
    "warnings",
    "mjx_cost",
)


def empty_record(object_id: str, category: str = "") -> dict:
    """A record with every field present (values None / empty) and status "skipped"."""
    rec = {k: None for k in RECORD_FIELDS}
    rec.update(
        id=str(object_id),
        category=category,
        status="skipped",
        front_axis=FRONT_AXIS,
        scale=1.0,
        joints=[],
        links=[],
        warnings=[],
    )
    return rec


def write_json_atomic(path: str | Path, obj) -> None:
    """Write JSON to `path` via a temp file in the same folder and os.replace."""
    fileio.write_json(path, obj)


def build_manifest(out_root: str | Path, dataset_root: str, config: dict) -> dict:
    """Collect every `<out_root>/*/record.json` into one manifest dict."""
    out_root = Path(out_root)
    objects = {}
    for rec_path in sorted(out_root.glob("*/record.json")):
        try:
            rec = json.loads(rec_path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        objects[rec["id"]] = rec
    objects = dict(sorted(objects.items()))
    counts = {s: sum(r["status"] == s for r in objects.values()) for s in STATUSES}
    return {
        "schema_version": SCHEMA_VERSION,
        "dataset_root": str(dataset_root),
        "updated": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "config": config,
        "counts": counts,
        "objects": objects,
    }


def load_manifest(path: str | Path) -> dict:
    """Read a manifest (the file, or the folder holding `manifest.json`) and check its schema.

    Returns:
      the manifest dict (see module docstring); records keep every field of RECORD_FIELDS.
    Raises:
      FileNotFoundError / ValueError with the path and what is wrong.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "manifest.json"
    if not path.is_file():
        raise FileNotFoundError(f"manifest not found: {path} (run `crayon-convert` first)")
    man = json.loads(path.read_text())
    if man.get("schema_version") != SCHEMA_VERSION:
        raise ValueError(f"{path}: schema_version {man.get('schema_version')} != {SCHEMA_VERSION}")
    for oid, rec in man.get("objects", {}).items():
        missing = [k for k in RECORD_FIELDS if k not in rec]
        if missing or rec["status"] not in STATUSES:
            raise ValueError(f"{path}: object {oid} record is invalid (missing {missing})")
    return man


def update_record(out_root: str | Path, object_id: str, **fields) -> dict:
    """Set fields of one object's record (e.g. `mjx_cost={...}`) and refresh `manifest.json`.

    The hook for results computed after conversion (the sim core's MJX cost). Both files are
    rewritten atomically; unknown field names raise KeyError.

    Returns:
      the updated record.
    """
    out_root = Path(out_root)
    unknown = sorted(set(fields) - set(RECORD_FIELDS))
    if unknown:
        raise KeyError(f"unknown record fields {unknown}; known: {RECORD_FIELDS}")
    rec_path = out_root / str(object_id) / "record.json"
    if not rec_path.is_file():
        raise FileNotFoundError(f"no record for object {object_id}: {rec_path}")
    rec = json.loads(rec_path.read_text())
    rec.update(fields)
    write_json_atomic(rec_path, rec)
    old = (
        json.loads((out_root / "manifest.json").read_text())
        if (out_root / "manifest.json").is_file()
        else {}
    )
    man = build_manifest(out_root, old.get("dataset_root", ""), old.get("config", {}))
    write_json_atomic(out_root / "manifest.json", man)
    return rec
