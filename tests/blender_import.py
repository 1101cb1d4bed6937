"""Import strand files with Blender's own importers and dump what Blender built.

Runs inside an interpreter that has Blender as a Python module (``bpy``, extra [dcc]);
``tests/test_blender.py`` starts it as a subprocess:

    python tests/blender_import.py JOBS.json

``JOBS.json`` is a list of jobs; before each the factory settings are loaded (an empty
scene).

- Import, ``{"file": ..., "out": ..., "kwargs": {...}}``: the file is imported with the
  importer of its extension (``kwargs`` are its options).
- Export, ``{"export": [files], "strands": npz, "curve_type": "POLY", "location": [3],
  "rotation": [3] (XYZ Euler, radians), "scale": [3], "out": ...}``: a hair ``Curves``
  object is built from the npz's ``points``/``offsets`` (object space) with that
  transform and written with Blender's exporter of each file's extension.

Either way ``out`` (.npz) receives, for each object ``k`` (by name), ``k/type``,
``k/scale`` (the object matrix's uniform scale) and: ``k/points`` (N, 3) world coordinates (the object's matrix applied, Blender units),
for ``CURVES`` objects ``k/offsets`` (curves + 1) and ``k/radius`` (N,) when present; for
``MESH`` objects ``k/edges`` (E, 2), ``k/faces`` (number of polygons) and
``k/color_srgb`` (N, 4) from the first colour attribute on points.
"""
import json
import sys

import bpy
import numpy as np

IMPORTERS = {
    "abc": lambda f, kw: bpy.ops.wm.alembic_import(filepath=f, **kw),
    "usda": lambda f, kw: bpy.ops.wm.usd_import(filepath=f, **kw),
    "usdc": lambda f, kw: bpy.ops.wm.usd_import(filepath=f, **kw),
    "usd": lambda f, kw: bpy.ops.wm.usd_import(filepath=f, **kw),
    "ply": lambda f, kw: bpy.ops.wm.ply_import(filepath=f, **kw),
    "obj": lambda f, kw: bpy.ops.wm.obj_import(filepath=f, **kw),
    "glb": lambda f, kw: bpy.ops.import_scene.gltf(filepath=f, **kw),
}


def world(obj, co: np.ndarray) -> np.ndarray:
    m = np.array(obj.matrix_world, np.float64)
    return co @ m[:3, :3].T + m[:3, 3]


def dump(obj) -> dict:
    m = np.array(obj.matrix_world, np.float64)[:3, :3]
    d, out = obj.data, {"type": np.array(obj.type), "scale": np.array(abs(np.linalg.det(m)) ** (1 / 3))}
    if obj.type == "CURVES":
        n = len(d.points)
        co = np.zeros(3 * n, np.float32)
        d.points.foreach_get("position", co)
        out["points"] = world(obj, co.reshape(-1, 3).astype(np.float64))
        sizes = np.zeros(len(d.curves), np.int32)
        d.curves.foreach_get("points_length", sizes)
        out["offsets"] = np.concatenate([[0], np.cumsum(sizes)])
        if "radius" in d.attributes:
            r = np.zeros(n, np.float32)
            d.attributes["radius"].data.foreach_get("value", r)
            out["radius"] = r
    elif obj.type == "MESH":
        n = len(d.vertices)
        co = np.zeros(3 * n, np.float32)
        d.vertices.foreach_get("co", co)
        out["points"] = world(obj, co.reshape(-1, 3).astype(np.float64))
        e = np.zeros(2 * len(d.edges), np.int32)
        d.edges.foreach_get("vertices", e)
        out["edges"] = e.reshape(-1, 2)
        out["faces"] = np.array(len(d.polygons))
        for a in d.attributes:
            if a.domain == "POINT" and a.data_type in ("FLOAT_COLOR", "BYTE_COLOR"):
                c = np.zeros(4 * n, np.float32)
                a.data.foreach_get("color_srgb", c)
                out["color_srgb"] = c.reshape(-1, 4)
                break
    elif obj.type == "CURVE":  # legacy curve object: splines and their points
        pts, sizes = [], []
        for s in d.splines:
            sp = s.bezier_points if s.type == "BEZIER" else s.points
            sizes.append(len(sp))
            pts += [tuple(p.co)[:3] for p in sp]
        out["points"] = world(obj, np.array(pts, np.float64).reshape(-1, 3))
        out["offsets"] = np.concatenate([[0], np.cumsum(sizes)])
    return out


EXPORTERS = {
    "abc": lambda f: bpy.ops.wm.alembic_export(filepath=f),
    "usda": lambda f: bpy.ops.wm.usd_export(filepath=f),
    "usdc": lambda f: bpy.ops.wm.usd_export(filepath=f),
}


def build_and_export(job) -> None:
    z = np.load(job["strands"])
    pts, off = z["points"].astype(np.float32), z["offsets"]
    curves = bpy.data.hair_curves.new("hair")
    curves.add_curves(np.diff(off).tolist())
    curves.points.foreach_set("position", pts.reshape(-1))
    curves.set_types(type=job.get("curve_type", "POLY"))
    obj = bpy.data.objects.new("hair", curves)
    bpy.context.scene.collection.objects.link(obj)
    obj.location, obj.rotation_euler, obj.scale = job["location"], job["rotation"], job["scale"]
    bpy.context.view_layer.update()
    for f in job["export"]:
        result = EXPORTERS[f.rsplit(".", 1)[-1].lower()](f)
        if "FINISHED" not in result:
            raise SystemExit(f"{f}: Blender's exporter returned {result}")


def main(jobs_file: str) -> None:
    with open(jobs_file) as f:
        jobs = json.load(f)
    for job in jobs:
        bpy.ops.wm.read_factory_settings(use_empty=True)  # a fresh, empty scene per job
        if "export" in job:
            build_and_export(job)
            np.savez(job["out"], **{f"{o.name}/{k}": v for o in bpy.data.objects for k, v in dump(o).items()})
            continue
        ext = job["file"].rsplit(".", 1)[-1].lower()
        result = IMPORTERS[ext](job["file"], job.get("kwargs", {}))
        if "FINISHED" not in result:
            raise SystemExit(f"{job['file']}: Blender's importer returned {result}")
        arrays = {}
        for obj in bpy.data.objects:
            for k, v in dump(obj).items():
                arrays[f"{obj.name}/{k}"] = v
        np.savez(job["out"], **arrays)


if __name__ == "__main__":
    main(sys.argv[1])
