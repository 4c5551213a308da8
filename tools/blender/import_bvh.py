# Imports a BVH file into Blender (headless) and prints what Blender made of it:
#   blender -b --factory-startup --python tools/blender/import_bvh.py -- FILE.bvh
# Debian's Blender 3.4 opens BVH files with mode 'rU', which its Python 3.11 rejects, so the
# script strips the 'U' before the importer runs.
import builtins
import sys

import bpy

_open = builtins.open


def _open_without_u(file, mode="r", *args, **kwargs):
    return _open(file, mode.replace("U", ""), *args, **kwargs)


builtins.open = _open_without_u

argv = sys.argv[sys.argv.index("--") + 1:]
path = argv[0]
bpy.ops.wm.read_factory_settings(use_empty=True)
result = bpy.ops.import_anim.bvh(filepath=path, update_scene_fps=True, update_scene_duration=True)
arm = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
scene = bpy.context.scene
first, last = (int(round(v)) for v in arm.animation_data.action.frame_range)
print("BLENDER_IMPORT result=%s bones=%d keyframes=%d..%d fps=%.2f" % (
    sorted(result), len(arm.data.bones), first, last, scene.render.fps))
hips = arm.pose.bones["Hips"]
for f in (first, (first + last) // 2, last):
    scene.frame_set(f)
    head = arm.matrix_world @ hips.head
    print("BLENDER_HIPS frame=%d x=%.1f y=%.1f z=%.1f" % (f, head.x, head.y, head.z))

