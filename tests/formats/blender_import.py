# Run by blender_import_test.cc inside Blender:
#   blender -b --factory-startup --python-exit-code 1 --python blender_import.py -- IN.glb OUT.json FPS ROOT
# Imports IN.glb with Blender's own glTF importer and writes what it saw: the armature's
# bones, the animation's frame range and the ROOT bone's head in world space at every
# frame, converted back to glTF axes (Blender is Z up: glTF (x, y, z) = Blender (x, z, -y)).
import json
import sys

import bpy

# Debian 12's Blender 3.4 glTF add-on still uses numpy's `np.bool`, which numpy 1.24 (the
# system numpy Blender runs on there) removed; restore the alias so the importer loads.
try:
    import numpy
    if not hasattr(numpy, "bool"):
        numpy.bool = bool
except ImportError:
    pass  # the add-on reports its own missing numpy (Debian: python3-numpy)

glb, out, fps, root = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
scene.render.fps = int(fps)
scene.render.fps_base = 1.0
bpy.ops.import_scene.gltf(filepath=glb)
armatures = [o for o in scene.objects if o.type == "ARMATURE"]
meshes = [o for o in scene.objects if o.type == "MESH"]
result = {"armatures": len(armatures), "meshes": len(meshes)}
if armatures:
    arm = armatures[0]
    result["bones"] = [b.name for b in arm.data.bones]
    action = arm.animation_data.action if arm.animation_data else None
    result["actions"] = [a.name for a in bpy.data.actions]
    if action is not None:
        start, end = (int(round(v)) for v in action.frame_range)
        result["frame_range"] = [start, end]
        path = []
        for f in range(start, end + 1):
            scene.frame_set(f)
            head = arm.matrix_world @ arm.pose.bones[root].head
            path.append([head.x, head.z, -head.y])
        result["root_path"] = path
with open(out, "w") as fh:
    json.dump(result, fh)
