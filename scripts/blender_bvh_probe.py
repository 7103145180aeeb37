"""Import a BVH with Blender's own importer (PyPI ``bpy``) and report what Blender sees.

Run with the Blender venv: ``.venv-blender/bin/python scripts/blender_bvh_probe.py FILE.bvh OUT.json
[FRAME ...]`` (frames 0-based). Writes bone count and names, frame range, scene fps and the world
position of every bone's head at the given frames, in Blender's axes (Z up): the importer maps BVH
(x, y, z) with Y up to Blender (x, -z, y) (axis_forward='-Z', axis_up='Y', its defaults).
"""

import json
import sys

import bpy


def main(path: str, out: str, frames: list[int]) -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_anim.bvh(
        filepath=path,
        global_scale=1.0,
        frame_start=1,
        use_fps_scale=False,
        update_scene_fps=True,
        update_scene_duration=True,
        rotate_mode="NATIVE",
        axis_forward="-Z",
        axis_up="Y",
    )
    arm = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
    scene = bpy.context.scene
    positions = {}
    for f in frames:
        scene.frame_set(f + 1)  # imported at frame_start=1
        bpy.context.view_layer.update()
        positions[str(f)] = {pb.name: list(arm.matrix_world @ pb.head) for pb in arm.pose.bones}
    action = arm.animation_data.action if arm.animation_data else None
    report = {
        "n_bones": len(arm.data.bones),
        "bone_names": [b.name for b in arm.data.bones],
        "frame_start": scene.frame_start,
        "frame_end": scene.frame_end,
        "action_frame_range": list(action.frame_range) if action else None,
        "fps": scene.render.fps / scene.render.fps_base,
        "positions": positions,
    }
    with open(out, "w") as fh:
        json.dump(report, fh)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], [int(a) for a in sys.argv[3:]])
