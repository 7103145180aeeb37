"""The README's retargeting picture: one generated frame on the model's skeleton (SeG, 51 joints)
and the same frame written on the GENEA 2020 rig (the format sample in ../shared/data, 57 joints),
side by side, as ``python -m cgvu generate --target-skeleton`` writes it.

    .venv/bin/python scripts/make_retarget_picture.py [OUT.png]   (default assets/retarget.png)
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

from cgvu import bvh, paths
from cgvu.outputs import generate_to_dir, render
from cgvu.pipeline import GenerationRequest
from cgvu.skeleton import motion_positions


def main(out: Path) -> int:
    import imageio.v3 as iio

    rig = paths.genea_format_dir() / "bvhFile.bvh"
    wav = paths.ASSETS / "examples" / "big_fish.wav"
    text = wav.with_suffix(".txt").read_text().strip()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        generate_to_dir(GenerationRequest(audio=wav, text=text, samples=1, seed=0, check_text=False), tmp / "src")
        generate_to_dir(
            GenerationRequest(audio=wav, text=text, samples=1, seed=0, check_text=False, target_skeleton=rig), tmp / "rig"
        )
        src, tgt = bvh.read(tmp / "src" / "sample_1.bvh"), bvh.read(tmp / "rig" / "sample_1.bvh")
        ps, pt = motion_positions(src), motion_positions(tgt)
        # the frame where the hands are highest above the hips: a visible gesture
        hips = ps[:, 0, 1]
        wrists = [src.skeleton.index(n) for n in ("LeftWrist", "RightWrist")]
        f = int(np.argmax(ps[:, wrists, 1].max(axis=1) - hips))
        a = render.render_frame_png(
            ps[f],
            src.skeleton.parents,
            tmp / "a.png",
            size=(420, 480),
            title=f"model skeleton (SeG, {src.skeleton.n_joints} joints)",
        )
        b = render.render_frame_png(
            pt[f], tgt.skeleton.parents, tmp / "b.png", size=(420, 480), title=f"GENEA 2020 rig ({tgt.skeleton.n_joints} joints)"
        )
        img = np.concatenate([iio.imread(a), iio.imread(b)], axis=1)
    iio.imwrite(out, img)
    print(f"wrote {out} (frame {f}, {f / 20:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else paths.ASSETS / "retarget.png"))
