# Imports a BVH or glTF binary into Blender and writes the world positions of every bone at chosen frames, so that
# a test can compare what Blender sees with the motion that was exported (tests/blender_import.rs).
#
#   blender -b --factory-startup --python scripts/blender_positions.py -- FILE.bvh|FILE.glb OUT.json [STEP]
#
# Every STEP-th frame of the motion (default 10) is sampled, frame k of the motion being the action's first frame
# plus k. OUT.json: {"frames": {"k": {"BONE": [x, y, z], "BONE/tail": [x, y, z], ...}}, "first": f, "last": l},
# positions in metres in the files' own axes (Y up): Blender's Z-up world (x, y, z) is written as (x, z, -y).
#
# BVH files are imported with the settings README gives (scale 1, forward -Z, up Y, rotation native), glTF with
# the importer's defaults. Two shims make Debian's Blender 3.4 work with Debian's Python 3.11 and NumPy 1.24,
# which it was not written for: its BVH importer opens files in mode "rU" (gone since Python 3.11) and its glTF
# mesh importer uses `numpy.bool` (gone since NumPy 1.24). Neither changes what is imported.
import builtins
import json
import sys

import bpy
import numpy

if not hasattr(numpy, "bool"):
    numpy.bool = bool


def open_without_u(file, mode="r", *args, **kwargs):
    return builtins.open(file, mode.replace("U", ""), *args, **kwargs)


argv = sys.argv[sys.argv.index("--") + 1:]
path, out = argv[0], argv[1]
step = int(argv[2]) if len(argv) > 2 else 10

bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
scene.render.fps = 20
if path.lower().endswith(".glb") or path.lower().endswith(".gltf"):
    bpy.ops.import_scene.gltf(filepath=path)
else:
    import io_anim_bvh.import_bvh as import_bvh

    import_bvh.open = open_without_u
    bpy.ops.import_anim.bvh(
        filepath=path,
        global_scale=1.0,
        axis_forward="-Z",
        axis_up="Y",
        rotate_mode="NATIVE",
        update_scene_fps=True,
        update_scene_duration=True,
    )

armatures = [o for o in bpy.data.objects if o.type == "ARMATURE"]
if len(armatures) != 1:
    sys.exit(f"expected one armature, found {[o.name for o in armatures]}")
arm = armatures[0]
action = arm.animation_data.action
first, last = (int(round(f)) for f in action.frame_range)


def y_up(v):
    w = arm.matrix_world @ v
    return [w.x, w.z, -w.y]


frames = {}
for k in range(0, last - first + 1, step):
    scene.frame_set(first + k)
    bones = {}
    for bone in arm.pose.bones:
        bones[bone.name] = y_up(bone.head)
        bones[bone.name + "/tail"] = y_up(bone.tail)
    frames[str(k)] = bones

with open(out, "w") as f:
    json.dump({"first": first, "last": last, "frames": frames}, f)
print(f"{path}: {len(frames)} frames of {len(arm.pose.bones)} bones -> {out}")
