"""Offscreen skeleton rendering on real SeG and GENEA motion: files, decoding, audio, framing."""

from __future__ import annotations

import re
import subprocess

import imageio.v3 as iio
import imageio_ffmpeg
import numpy as np
import pytest
import soundfile as sf

from cgvu import bvh, paths
from cgvu.outputs import render
from cgvu.skeleton import motion_positions

FPS = 20
GENEA_BVH = paths.genea_format_dir() / "bvhFile.bvh"


@pytest.fixture(scope="module")
def seg_take():
    """2 s of a real SeG take at 20 fps (every 3rd frame of the 60 fps capture): (40, 51, 3)."""
    try:
        root = paths.seg_dir()
    except FileNotFoundError as e:
        pytest.skip(str(e))
    motion = bvh.read(root / "bvh" / "PALMS_FRONT-2.bvh")
    return motion_positions(motion)[::3][:40], motion.skeleton.parents


@pytest.fixture(scope="module")
def genea_take():
    if not GENEA_BVH.is_file():
        pytest.skip(f"{GENEA_BVH} not found")
    motion = bvh.read(GENEA_BVH)
    return motion_positions(motion), motion.skeleton.parents


def skeleton_mask(img: np.ndarray) -> np.ndarray:
    """Pixels of the skeleton: coloured limbs (saturated) or the grey spine (dark). The background
    (~247) and the floor (~214) are light and unsaturated."""
    img = img[..., :3].astype(int)
    saturated = img.max(-1) - img.min(-1) > 60
    dark = img.mean(-1) < 120
    return saturated | dark


def assert_inside(mask: np.ndarray, min_pixels: int = 300):
    assert mask.sum() > min_pixels, "frame is (nearly) blank"
    ys, xs = np.nonzero(mask)
    h, w = mask.shape
    assert ys.min() > 2 and xs.min() > 2 and ys.max() < h - 3 and xs.max() < w - 3, (
        f"skeleton touches the border: rows {ys.min()}..{ys.max()} of {h}, cols {xs.min()}..{xs.max()} of {w}"
    )
    assert ys.max() - ys.min() > 0.5 * h, "skeleton should fill most of the frame height"


def probe(path) -> str:
    """ffmpeg's description of a media file (stream lines, duration)."""
    out = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path)], capture_output=True, text=True)
    return out.stderr


def duration_s(info: str) -> float:
    h, m, s = re.search(r"Duration: (\d+):(\d+):([\d.]+)", info).groups()
    return int(h) * 3600 + int(m) * 60 + float(s)


def test_facing_is_plus_z_in_seg_and_genea_and_follows_a_turn(seg_take, genea_take):
    for pos, parents in (seg_take, genea_take):
        f = render.facing_direction(pos, parents)
        assert f[1] == 0 and np.isclose(np.linalg.norm(f), 1)
        assert f[2] > 0.95, f
    pos, parents = seg_take
    turn = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])  # +90 deg about Y: +Z -> +X
    assert render.facing_direction(pos @ turn.T, parents)[0] > 0.95


@pytest.mark.slow
def test_video_with_audio_decodes_with_the_right_frames_size_and_streams(seg_take, tmp_path):
    pos, parents = seg_take
    T = len(pos)
    wav = tmp_path / "speech.wav"
    sr = 16000
    t = np.arange(int(1.5 * sr)) / sr  # shorter than the motion: padded to the video's length
    sf.write(wav, 0.2 * np.sin(2 * np.pi * 220 * t), sr)
    out = render.render_video(pos, parents, tmp_path / "clip.mp4", fps=FPS, audio_path=wav, size=(320, 256))
    assert out == tmp_path / "clip.mp4" and out.stat().st_size > 1000
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp left

    frames = list(imageio_ffmpeg.read_frames(str(out)))
    meta, frames = frames[0], frames[1:]
    assert tuple(meta["size"]) == (320, 256)
    assert abs(len(frames) - T) <= 1
    for i in (0, T // 2, T - 1):
        assert_inside(skeleton_mask(np.frombuffer(frames[i], np.uint8).reshape(256, 320, 3)), 200)

    info = probe(out)
    assert re.search(r"Video: h264.*yuv420p", info), info
    assert re.search(r"Audio: aac", info), info
    assert abs(duration_s(info) - T / FPS) < 0.2, info


def test_the_speech_in_every_video_is_in_sync_and_as_long_as_the_motion(seg_take, tmp_path):
    """Clicks at uneven times: decoded from each MP4 (the samples' and the side-by-side, which copy
    one encoded track) they sit where they are in the speech file, to 1 ms; speech longer than the
    motion is cut to it, shorter speech padded with silence to it."""
    pos, parents = seg_take  # 2 s at 20 fps
    sr = 16000
    clicks_s = (0.10, 0.55, 1.35, 2.60)  # the last one after the motion's end

    def envelope(x):
        return np.convolve(np.abs(x), np.ones(80) / 80, "same")

    for name, length_s in (("long", 3.0), ("short", 1.5)):
        y = np.zeros(int(length_s * sr))
        for c in clicks_s:
            k = int(c * sr)
            if k + 400 <= len(y):
                y[k : k + 400] = 0.5 * np.sin(2 * np.pi * 400 * np.arange(400) / sr)
        wav = tmp_path / f"{name}.wav"
        sf.write(wav, y, sr)
        paths = [tmp_path / f"{name}_a.mp4", tmp_path / f"{name}_b.mp4"]
        both = tmp_path / f"{name}_ab.mp4"
        render.render_samples([pos, pos], parents, paths, side_by_side_path=both, fps=FPS, audio_path=wav, cell_size=(80, 100))
        ref = envelope(np.concatenate([y, np.zeros(2 * sr)])[: 2 * sr])  # what the videos should hold
        for path in [*paths, both]:
            pcm = subprocess.run(
                [
                    imageio_ffmpeg.get_ffmpeg_exe(),
                    "-loglevel",
                    "error",
                    "-i",
                    str(path),
                    "-f",
                    "s16le",
                    "-ac",
                    "1",
                    "-ar",
                    f"{sr}",
                    "-",
                ],
                capture_output=True,
                check=True,
            ).stdout
            got = envelope(np.frombuffer(pcm, np.int16) / 32768.0)
            assert abs(len(got) - 2 * sr) <= sr // 50, (path.name, len(got))  # 2 s, within 20 ms
            n = len(ref) + len(got)  # the cross-correlation's peak within half a second either way
            corr = np.fft.irfft(np.fft.rfft(got, n) * np.conj(np.fft.rfft(ref, n)), n)
            lags = np.arange(n)
            lags[lags > n // 2] -= n
            near = np.abs(lags) <= sr // 2
            lag = int(lags[near][np.argmax(corr[near])])
            assert abs(lag) <= 16, (path.name, lag)  # 1 ms


def test_video_without_audio_has_no_audio_stream(seg_take, tmp_path):
    pos, parents = seg_take
    out = render.render_video(pos[:10], parents, tmp_path / "silent.mp4", fps=FPS, size=(160, 160))
    info = probe(out)
    assert "Video: h264" in info and "Audio:" not in info


def test_a_failure_mid_video_leaves_no_file(seg_take, tmp_path, monkeypatch):
    pos, parents = seg_take
    calls = {"n": 0}
    real = render._Scene.frame

    def failing(self, poses, **kw):
        calls["n"] += 1
        if calls["n"] > 3:
            raise RuntimeError("boom")
        return real(self, poses, **kw)

    monkeypatch.setattr(render._Scene, "frame", failing)
    with pytest.raises(RuntimeError, match="boom"):
        render.render_video(pos, parents, tmp_path / "broken.mp4", size=(160, 160))
    assert list(tmp_path.iterdir()) == []


def test_frame_png_is_a_front_view_inside_the_picture(seg_take, genea_take, tmp_path):
    for k, (pos, parents) in enumerate((seg_take, genea_take)):
        png = render.render_frame_png(pos[0], parents, tmp_path / f"pose{k}.png")
        img = iio.imread(png)
        assert img.shape[:2] == (480, 480)
        assert np.all(img[2, 2, :3] > 230)  # light background
        assert_inside(skeleton_mask(img))
        # Seen from the front, the character's left (blue) is on the picture's right.
        rgb = img[..., :3].astype(int)
        blue = rgb[..., 2] - rgb[..., 0] > 60
        red = rgb[..., 0] - rgb[..., 2] > 60
        assert blue.sum() > 50 and red.sum() > 50
        assert np.nonzero(blue)[1].mean() > np.nonzero(red)[1].mean() + 20


def test_title_is_drawn_above_the_body(seg_take, tmp_path):
    pos, parents = seg_take
    img = iio.imread(render.render_frame_png(pos[0], parents, tmp_path / "t.png", title="Hello"))
    plain = iio.imread(render.render_frame_png(pos[0], parents, tmp_path / "p.png"))

    def black_on_top(a):
        return int((a[:40, :, :3].max(-1) < 40).sum())  # text is black, the head dark grey

    assert black_on_top(img) > 100 and black_on_top(plain) == 0
    assert_inside(skeleton_mask(img[40:]))  # the body was moved down to make room for it


@pytest.mark.slow
def test_side_by_side_shows_every_sample_in_its_own_view(seg_take, tmp_path):
    pos, parents = seg_take
    samples = [pos[:12], pos[12:24], pos[24:36]]
    out = render.render_side_by_side(samples, parents, tmp_path / "three.mp4", fps=FPS, cell_size=(160, 200))
    frames = list(imageio_ffmpeg.read_frames(str(out)))
    meta, frames = frames[0], frames[1:]
    assert tuple(meta["size"]) == (480, 200)
    assert abs(len(frames) - 12) <= 1
    img = np.frombuffer(frames[5], np.uint8).reshape(200, 480, 3)
    for c in range(3):
        cell = skeleton_mask(img[30:, 160 * c : 160 * (c + 1)])  # below the "sample i" label
        assert cell.sum() > 100, f"view {c + 1} is empty"
        xs = np.nonzero(cell)[1]
        assert xs.min() > 2 and xs.max() < 157, f"view {c + 1} spills over its cell"


def test_layouts_and_bad_inputs(seg_take, tmp_path):
    pos, parents = seg_take
    assert render.side_by_side_layout(4) == (1, 4)
    assert render.side_by_side_layout(5) == (2, 3)
    assert render.side_by_side_layout(8) == (2, 4)
    with pytest.raises(ValueError, match="1..8 samples"):
        render.render_side_by_side([pos] * 9, parents, tmp_path / "x.mp4")
    with pytest.raises(ValueError, match="same"):
        render.render_side_by_side([pos, pos[:5]], parents, tmp_path / "x.mp4")
    with pytest.raises(ValueError, match=r"\(T, J, 3\)"):
        render.render_video(pos[..., :2], parents, tmp_path / "x.mp4")
    with pytest.raises(ValueError, match="parents"):
        render.render_video(pos, parents[:-1], tmp_path / "x.mp4")
    with pytest.raises(ValueError, match="even"):
        render.render_video(pos, parents, tmp_path / "x.mp4", size=(481, 480))
    with pytest.raises(ValueError, match=r"\(J, 3\)"):
        render.render_frame_png(pos, parents, tmp_path / "x.png")
    with pytest.raises(ValueError, match=".mp4"):
        render.render_video(pos, parents, tmp_path / "x.avi")
    with pytest.raises(FileNotFoundError):
        render.render_video(pos, parents, tmp_path / "x.mp4", audio_path=tmp_path / "none.wav")
    # the several-view renders check their inputs alike (one shared check), before drawing anything
    two = [tmp_path / "a.mp4", tmp_path / "b.mp4"]
    for call in (
        lambda **kw: render.render_side_by_side([pos, pos], parents, tmp_path / "x.mp4", **kw),
        lambda **kw: render.render_samples([pos, pos], parents, two, tmp_path / "x.mp4", **kw),
    ):
        with pytest.raises(ValueError, match="one label per sample"):
            call(labels=["only one"])
        with pytest.raises(ValueError, match="even"):
            call(cell_size=(321, 400))
    with pytest.raises(ValueError, match="parents"):
        render.render_side_by_side([pos, pos], parents[:-1], tmp_path / "x.mp4")
    with pytest.raises(ValueError, match="parents"):
        render.render_samples([pos, pos], parents[:-1], two)
    with pytest.raises(ValueError, match="same"):
        render.render_samples([pos, pos[:5]], parents, two)
    with pytest.raises(ValueError, match="one video path per sample"):
        render.render_samples([pos, pos], parents, two[:1])
    assert list(tmp_path.iterdir()) == []


def test_an_encoder_failure_says_what_ffmpeg_said_and_leaves_no_file(seg_take, tmp_path, monkeypatch):
    pos, parents = seg_take
    monkeypatch.setattr(render, "_X264_PRESET", "no-such-preset")
    with pytest.raises(RuntimeError, match="ffmpeg could not encode the videos .*no-such-preset"):
        render.render_samples([pos[:8], pos[8:16]], parents, [tmp_path / "a.mp4", tmp_path / "b.mp4"], tmp_path / "ab.mp4")
    assert list(tmp_path.iterdir()) == []


def test_speech_ffmpeg_cannot_read_says_so_and_leaves_no_file(seg_take, tmp_path, monkeypatch):
    """The speech's AAC track is encoded beside the scene's set-up: a file ffmpeg cannot read stops
    the render with ffmpeg's reason once the video needs it, and nothing is left behind (the track's
    temporary folder included)."""
    import tempfile

    pos, parents = seg_take
    junk = tmp_path / "in" / "speech.wav"
    junk.parent.mkdir()
    junk.write_bytes(b"RIFF\x00\x00 not a wave file" * 10)
    out = tmp_path / "out"
    out.mkdir()
    own_tmp = tmp_path / "tmp"
    own_tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(own_tmp))  # where the track's folder goes
    with pytest.raises(RuntimeError, match="could not read the speech .*speech.wav: .+"):
        render.render_samples([pos[:8], pos[8:16]], parents, [out / "a.mp4", out / "b.mp4"], out / "ab.mp4", audio_path=junk)
    assert list(out.iterdir()) == []
    assert list(own_tmp.iterdir()) == []


@pytest.mark.parametrize("cell, bottom_up", [((160, 200), False), ((320, 400), True)], ids=["supersampled", "as-read-back"])
def test_render_samples_crops_each_sample_from_one_side_by_side_pass(seg_take, tmp_path, cell, bottom_up):
    """Small pictures are supersampled and shrunk; big ones go to ffmpeg as read back, bottom row
    first, and its vflip turns them. Either way each video is the drawn picture, top row first."""
    pos, parents = seg_take
    T = 12
    samples = [pos[:T], pos[5 : 5 + T] + np.array([0.0, 0.0, 3.0]), pos[10 : 10 + T]]
    wav = tmp_path / "speech.wav"
    sf.write(wav, 0.2 * np.sin(2 * np.pi * 220 * np.arange(16000) / 16000), 16000)
    names = [tmp_path / f"s{k}.mp4" for k in range(3)]
    render.render_samples(
        samples, parents, names, side_by_side_path=tmp_path / "all.mp4", fps=FPS, audio_path=wav, cell_size=cell
    )
    frames = list(imageio_ffmpeg.read_frames(str(tmp_path / "all.mp4")))[1:]
    cw, ch = cell
    full = [np.frombuffer(f, np.uint8).reshape(ch, 3 * cw, 3) for f in frames]
    assert len(full) == T
    # the video is the picture as drawn, top row first: a frame turned upside down differs by far more
    labels = [f"sample {k + 1}" for k in range(3)]
    scene = render._Scene(samples, parents, (3 * cw, ch), (1, 3), labels=labels, title=None)
    try:
        assert scene.bottom_up == bottom_up
        if not bottom_up:  # a supersampled picture is shrunk, then turned: never as read back
            with pytest.raises(ValueError, match="supersampling"):
                scene.frame([s[0] for s in samples], bottom_up=True)
        drawn = scene.frame([s[T // 2] for s in samples]).astype(int)
    finally:
        scene.close()
    assert np.abs(full[T // 2].astype(int) - drawn).mean() < 3
    assert np.abs(full[T // 2].astype(int) - drawn[::-1]).mean() > 10
    for k, path in enumerate(names):
        info = probe(path)
        assert info.count("Video:") == 1 and info.count("Audio:") == 1, info  # one stream each
        frames = list(imageio_ffmpeg.read_frames(str(path)))
        assert tuple(frames[0]["size"]) == (cw, ch) and len(frames) - 1 == T
        img = np.frombuffer(frames[1 + T // 2], np.uint8).reshape(ch, cw, 3).astype(int)
        own = full[T // 2][:, cw * k : cw * (k + 1)].astype(int)
        assert np.abs(img - own).mean() < 6  # the sample's video is its cell (up to encoding)
        assert_inside(skeleton_mask(img.astype(np.uint8)), 100)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_uncapped_culled_bones_draw_the_picture_of_capped_unculled_ones(seg_take, genea_take, monkeypatch):
    """The drawing shortcuts (bones without caps, back faces culled) must not change what is seen:
    every bone end lies inside a joint sphere, every mesh is seen from outside. Both skeletons
    (SeG with fingers, GENEA), a single supersampled view and a 3-view picture, several poses."""
    for pos, parents in (seg_take, genea_take):
        frames = pos[:: max(1, len(pos) // 4)][:4]
        for size, shape, n in (((480, 480), (1, 1), 1), ((480, 200), (1, 3), 3)):
            pictures = []
            for caps, cull in ((True, False), (False, True)):
                monkeypatch.setattr(render, "_BONE_CAPS", caps)
                monkeypatch.setattr(render, "_CULL_BACK_FACES", cull)
                scene = render._Scene([frames] * n, parents, size, shape, labels=None, title=None)
                try:
                    pictures.append(np.stack([scene.frame([f] * n) for f in frames]).astype(int))
                finally:
                    scene.close()
            before, after = pictures
            assert skeleton_mask(before[0]).sum() > 300  # something was drawn
            changed = np.abs(before - after).max(-1) > 16
            assert changed.sum() <= 1e-4 * changed.size, f"{changed.sum()} of {changed.size} pixels differ"


def test_the_skeleton_mesh_places_bones_as_vtk_glyphs_do(seg_take):
    """Each bone of the one-mesh skeleton is VTK's own glyph of a unit cylinder along x
    (``vtkGlyph3D``: turned onto the bone, scaled to its length and radius, at its middle), vertex
    for vertex; a bone along -x too (VTK's special case). The joints are spheres at the joints."""
    import pyvista as pv
    import vtk
    from vtkmodules.util.numpy_support import vtk_to_numpy

    pos, parents = seg_take
    pose = pos[7].copy()
    pose[2] = pose[1] + [-7.0, 0.0, 0.0]  # one bone exactly along -x
    forward = render.facing_direction(pos, parents)
    style = render._style(pos, parents, forward)
    plotter = pv.Plotter(off_screen=True, window_size=[64, 64])
    try:
        skel = render._SkeletonActor(plotter, pose, parents, style)
        mesh_points = vtk_to_numpy(skel.mesh.GetPoints().GetData())
        checked = 0
        for part_bones, template, _, where in skel._bones:
            got = mesh_points[where].reshape(-1, len(template), 3)
            for k, b in enumerate(skel._child[part_bones]):
                d = pose[b] - pose[parents[b]]
                cyl = vtk.vtkCylinderSource()
                cyl.SetResolution(render._TUBE_SIDES["hand" if style.hand[b] else "body"])
                cyl.SetRadius(1.0)
                cyl.SetHeight(1.0)
                cyl.SetCapping(render._BONE_CAPS)
                shape = vtk.vtkTransform()
                shape.Scale(np.linalg.norm(d), style.tube_r[b], style.tube_r[b])
                shape.RotateZ(-90.0)
                placed = vtk.vtkTransformFilter()
                placed.SetInputConnection(cyl.GetOutputPort())
                placed.SetTransform(shape)
                centre = pv.PolyData(np.array([pose[parents[b]] + 0.5 * d]))
                centre.point_data["dir"] = np.array([d])
                centre.point_data.active_vectors_name = "dir"
                glyph = vtk.vtkGlyph3D()
                glyph.SetInputData(centre)
                glyph.SetSourceConnection(placed.GetOutputPort())
                glyph.SetVectorModeToUseVector()
                glyph.OrientOn()
                glyph.ScalingOff()
                glyph.Update()
                want = vtk_to_numpy(glyph.GetOutput().GetPoints().GetData())
                np.testing.assert_allclose(got[k], want, atol=1e-3)  # cm, float32 storage
                checked += 1
        assert checked == len(parents) - 1
        for idx, shape, where in skel._joints:
            spheres = mesh_points[where].reshape(shape.shape)
            np.testing.assert_allclose(spheres.mean(axis=1), pose[idx], atol=1e-3)
    finally:
        plotter.close()


def test_the_view_difference_is_0_for_one_motion_and_grows_with_the_pose_gap(seg_take, tmp_path):
    """cgvu.eval.diagnostics.view_difference on side-by-side videos: the same motion in every view
    is 0 (the labels' text is left out), another stretch of the take in one view is more, and the
    more views differ the more it is."""
    from cgvu.eval.diagnostics import view_difference

    pos, parents = seg_take
    clip = pos[:16]

    def diff(samples, name):
        return view_difference(render.render_side_by_side(samples, parents, tmp_path / name, fps=FPS, cell_size=(160, 200)), 3)

    same = diff([clip, clip, clip], "same.mp4")
    one = diff([clip, clip, pos[-16:]], "one.mp4")
    two = diff([clip, pos[-16:], pos[-16:][::-1]], "two.mp4")
    assert same < 0.01 and one > 0.05 and two > one
    with pytest.raises(ValueError, match="2 or more views"):
        view_difference(tmp_path / "same.mp4", 1)
