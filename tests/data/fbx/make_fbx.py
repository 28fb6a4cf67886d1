"""Make the FBX test files with Blender, and the OBJ each one was exported beside.

Run with Blender's Python module (PyPI ``bpy``; these files came from bpy 5.0.1):

    python tests/data/fbx/make_fbx.py          # with the python that has bpy

The files are committed; the tests only read them. They are exported by Blender's own FBX
exporter (binary FBX 7.4: Blender cannot write ASCII FBX, so ``ascii_quad.fbx`` beside them
is written by hand from the format, see tests/test_fbx.py) and by Blender's OBJ exporter,
never by aobake. Blender's FBX files hold a creation time, so a rerun changes their bytes
but not their content.

Files
-----
plane_sphere.fbx / .obj
    "ground", a 4 x 4 quad grid, and "ball", a smooth UV sphere (quads, triangle fans at
    the poles) squashed along its own axis, turned and lifted, parented to the empty "rig"
    (translated, turned about up, scaled 1.5). Two UV layers on each mesh: "UVMap" (the
    ground in the left half, the ball in the right) and "lightmap" (the ground in the lower
    half, the ball in the upper). The FBX has Blender's default settings: Y up, -Z forward,
    centimetres (the scene's metres written as 100 units, ``UnitScaleFactor`` 1), tangents
    and binormals of every UV layer. The OBJ (Y up, -Z forward, metres) holds "UVMap".
plane_sphere_lightmap.obj
    The same with "lightmap" as the OBJ's one UV set.
plane_sphere_zup_m.fbx
    The same scene with Z up, Y forward, in metres (``UnitScaleFactor`` 100).
ngon.fbx / ngon_tri.obj
    "ell", one concave L-shaped hexagon (an ngon), and "tri_quad", a non-planar quad beside
    it. The OBJ is Blender's own triangulation of the same faces.
pair_low.fbx / pair_high.fbx
    High-to-low pairs for ``--match-names``: "crate_low" and "drum_low" (a box and a
    cylinder), "crate_high" and "drum_high" (the same shapes, bevelled and subdivided), side
    by side.
"""

from __future__ import annotations

import importlib
import math
from pathlib import Path

import bpy

bmesh = importlib.import_module("bmesh")  # only importable once bpy is

HERE = Path(__file__).resolve().parent


def new_bmesh():
    """An empty bmesh with the UV layer "UVMap" (bmesh's calc_uvs fills the first layer)."""
    bm = bmesh.new()
    bm.loops.layers.uv.new("UVMap")
    return bm


def reset():
    bpy.ops.wm.read_factory_settings(use_empty=True)


def mesh_object(name, bm, parent=None, smooth=False):
    me = bpy.data.meshes.new(name)
    for f in bm.faces:
        f.smooth = smooth
    bm.to_mesh(me)
    bm.free()
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    if parent is not None:
        ob.parent = parent
    return ob


def place_uvs(bm, layer_name, lo, hi):
    """Map the layer's UVs (made in 0-1 by bmesh) into the box lo..hi."""
    layer = bm.loops.layers.uv.get(layer_name) or bm.loops.layers.uv.new(layer_name)
    src = bm.loops.layers.uv[0]
    for f in bm.faces:
        for loop in f.loops:
            u, v = loop[src].uv
            loop[layer].uv = (lo[0] + (hi[0] - lo[0]) * u, lo[1] + (hi[1] - lo[1]) * v)


def plane_sphere():
    reset()
    bm = new_bmesh()
    bmesh.ops.create_grid(bm, x_segments=4, y_segments=4, size=2.0, calc_uvs=True)
    uv0 = bm.loops.layers.uv[0]
    place_uvs(bm, "lightmap", (0.05, 0.05), (0.95, 0.45))
    place_uvs(bm, uv0.name, (0.02, 0.02), (0.48, 0.98))
    ground = mesh_object("ground", bm)

    rig = bpy.data.objects.new("rig", None)
    bpy.context.scene.collection.objects.link(rig)
    rig.location = (0.3, -0.2, 0.0)
    rig.rotation_euler = (0.0, 0.0, math.radians(30))
    rig.scale = (1.5, 1.5, 1.5)

    bm = new_bmesh()
    bmesh.ops.create_uvsphere(bm, u_segments=16, v_segments=8, radius=0.6, calc_uvs=True)
    uv0 = bm.loops.layers.uv[0]
    place_uvs(bm, "lightmap", (0.05, 0.55), (0.95, 0.95))
    place_uvs(bm, uv0.name, (0.52, 0.02), (0.98, 0.98))
    ball = mesh_object("ball", bm, parent=rig, smooth=True)
    ball.location = (0.1, 0.0, 0.5)
    ball.rotation_euler = (math.radians(20), 0.0, math.radians(45))
    ball.scale = (1.0, 1.0, 0.7)
    for ob in (ground, ball):
        ob.data.uv_layers[0].name = "UVMap"
        ob.data.uv_layers.active = ob.data.uv_layers["UVMap"]
    bpy.context.view_layer.update()

    fbx(HERE / "plane_sphere.fbx")
    fbx(HERE / "plane_sphere_zup_m.fbx", axis_up="Z", axis_forward="Y", apply_scale_options="FBX_SCALE_UNITS")
    obj(HERE / "plane_sphere.obj")
    for ob in (ground, ball):
        ob.data.uv_layers.active = ob.data.uv_layers["lightmap"]
    obj(HERE / "plane_sphere_lightmap.obj")


def ngon():
    reset()
    bm = bmesh.new()
    ring = [(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)]  # an L: concave at (1, 1)
    verts = [bm.verts.new((x, y, 0.0)) for x, y in ring]
    face = bm.faces.new(verts)
    uv = bm.loops.layers.uv.new("UVMap")
    for loop in face.loops:
        x, y, _ = loop.vert.co
        loop[uv].uv = (0.05 + 0.2 * x, 0.05 + 0.2 * y)
    mesh_object("ell", bm)
    bm = bmesh.new()
    quad = [(3, 0, 0), (4, 0, 0.3), (4, 1, 0), (3, 1, 0.2)]  # not planar
    verts = [bm.verts.new(p) for p in quad]
    face = bm.faces.new(verts)
    uv = bm.loops.layers.uv.new("UVMap")
    for loop, st in zip(face.loops, [(0.55, 0.05), (0.95, 0.05), (0.95, 0.45), (0.55, 0.45)]):
        loop[uv].uv = st
    mesh_object("tri_quad", bm)
    fbx(HERE / "ngon.fbx", use_tspace=False)  # Blender computes no tangents for ngons
    obj(HERE / "ngon_tri.obj", export_triangulated_mesh=True)


def pair():
    for side in ("low", "high"):
        reset()
        bm = new_bmesh()
        bmesh.ops.create_cube(bm, size=1.0, calc_uvs=True)
        if side == "high":
            bmesh.ops.bevel(bm, geom=list(bm.edges), offset=0.08, segments=3, affect="EDGES")
        bmesh.ops.translate(bm, vec=(-0.8, 0.0, 0.5), verts=bm.verts)
        place_uvs(bm, bm.loops.layers.uv[0].name, (0.02, 0.02), (0.48, 0.98))
        mesh_object(f"crate_{side}", bm, smooth=side == "high")
        bm = new_bmesh()
        bmesh.ops.create_cone(bm, cap_ends=True, segments=12 if side == "low" else 48, radius1=0.45,
                              radius2=0.45, depth=1.0, calc_uvs=True)
        bmesh.ops.translate(bm, vec=(0.8, 0.0, 0.5), verts=bm.verts)
        place_uvs(bm, bm.loops.layers.uv[0].name, (0.52, 0.02), (0.98, 0.98))
        mesh_object(f"drum_{side}", bm, smooth=side == "high")
        fbx(HERE / f"pair_{side}.fbx", use_tspace=False)


def fbx(path, **options):
    settings = {"use_selection": False, "object_types": {"MESH", "EMPTY"}, "use_tspace": True,
                "bake_anim": False, "add_leaf_bones": False, "axis_up": "Y", "axis_forward": "-Z",
                "apply_scale_options": "FBX_SCALE_NONE", **options}
    bpy.ops.export_scene.fbx(filepath=str(path), **settings)


def obj(path, **options):
    settings = {"export_selected_objects": False, "export_uv": True, "export_normals": True,
                "export_materials": False, "forward_axis": "NEGATIVE_Z", "up_axis": "Y", "global_scale": 1.0,
                **options}
    bpy.ops.wm.obj_export(filepath=str(path), **settings)


if __name__ == "__main__":
    plane_sphere()
    ngon()
    pair()
