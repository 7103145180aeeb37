"""Import a GLB with Blender's own glTF importer (PyPI ``bpy``) and report what Blender sees.

Run with the Blender venv: ``.venv-blender/bin/python scripts/blender_gltf_probe.py FILE.glb FPS
OUT.json [FRAME ...]`` (frames 0-based). The scene's frame rate is set to FPS first (the importer
turns keyframe times into frames at the scene's rate). Writes the armature's bone count and names,
the action's frame range and the world position of every bone's head at the given frames, in
Blender's axes (Z up, metres): the importer maps glTF (x, y, z) with Y up to Blender (x, -z, y).
"""

import json
import sys

import bpy


def main(path: str, fps: float, out: str, frames: list[int]) -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = round(fps), round(fps) / fps
    bpy.ops.import_scene.gltf(filepath=path)
    arm = next(o for o in scene.objects if o.type == "ARMATURE")
    action = arm.animation_data.action if arm.animation_data else None
    first = action.frame_range[0] if action else scene.frame_start
    positions = {}
    for f in frames:
        scene.frame_set(int(round(first)) + f)
        bpy.context.view_layer.update()
        positions[str(f)] = {pb.name: list(arm.matrix_world @ pb.head) for pb in arm.pose.bones}
    report = {
        "n_bones": len(arm.data.bones),
        "bone_names": [b.name for b in arm.data.bones],
        "action_frame_range": list(action.frame_range) if action else None,
        "fps": scene.render.fps / scene.render.fps_base,
        "meshes": [o.name for o in scene.objects if o.type == "MESH"],
        "positions": positions,
    }
    with open(out, "w") as fh:
        json.dump(report, fh)


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]), sys.argv[3], [int(a) for a in sys.argv[4:]])
