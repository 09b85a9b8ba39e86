"""Run inside Blender (blender -b --factory-startup --python-exit-code 1 --python blender_report.py -- scene.obj):
import the OBJ with its MTL and print what Blender made of it as one JSON line.

Blender 3.4's default importer (wm.obj_import) reports the materials and polygons per material; its legacy
importer (import_scene.obj), which can split by group, reports the polygons per group and material.
"""

import json
import sys

import bpy


def polygons_by_object() -> dict:
    objects = {}
    for obj in bpy.data.objects:
        if obj.type == "MESH":
            used = {}
            for polygon in obj.data.polygons:
                name = obj.material_slots[polygon.material_index].name
                used[name] = used.get(name, 0) + 1
            objects[obj.name] = used
    return objects


path = sys.argv[sys.argv.index("--") + 1]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.wm.obj_import(filepath=path)
materials = {}
for material in bpy.data.materials:
    bsdf = material.node_tree.nodes.get("Principled BSDF")
    textures = [n.image.name for n in material.node_tree.nodes if n.type == "TEX_IMAGE" and n.image]
    materials[material.name] = {
        "color": list(bsdf.inputs["Base Color"].default_value)[:3],
        "alpha": bsdf.inputs["Alpha"].default_value,
        "textures": textures,
    }
default_import = polygons_by_object()

bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.obj(filepath=path, split_mode="ON", use_split_objects=True, use_split_groups=True)
groups = polygons_by_object()
print("ABSTAND_REPORT " + json.dumps({"materials": materials, "default_import": default_import, "groups": groups}))
