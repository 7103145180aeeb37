"""Offscreen skeleton rendering: joint positions -> MP4 (optionally with the speech) or PNG.

Conventions (those of ``cgvu.skeleton.motion_positions``): positions are ``(T, J, 3)`` in the
file's length unit (cm for SeG and GENEA), **Y is up**, and ``parents`` is ``(J,)`` with -1 for
the root and every parent before its children (BVH depth-first order).

Which way the character faces is read from the motion, not assumed: the toes (the lowest leaf
joints) point forward of their parents (the feet). In both SeG and GENEA 2020 data this gives +Z
(the left side is +X: ``left = up x forward``); +Z is also the fallback for skeletons without
legs. The camera sits in front, slightly above (``_ELEVATION_DEG``), looking at the body, with a
perspective view that is computed once from all frames (of all samples), so it never moves.

Drawing: bones are tubes and joints spheres (sized from the body height, so any length unit
works); hand joints (the subtree of a joint with at least 3 children made only of short bones)
are drawn thin. Joints on the character's left are blue, on the right red, centre grey. Frames are
streamed to imageio-ffmpeg's ffmpeg (H.264, yuv420p; AAC speech padded or cut to the video's
length), so clip length is bounded only by disk, and the MP4 appears atomically.

One triangle mesh per sample (a sphere per joint, an open cylinder per bone) is built once; per
frame only its vertex positions and the bones' normals are overwritten in place (numpy), then the
window is rendered and read back.
"""

from __future__ import annotations

import copy
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from cgvu.config import MAX_SAMPLES
from cgvu.errors import UserError
from cgvu.io import atomic_path

# Without this VTK first tries X and warns "bad X server connection" before falling back to EGL
# (VTK 9.7 offscreen: with no display it renders through EGL, Mesa llvmpipe).
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

_ELEVATION_DEG = 12.0  # camera slightly above the body centre, so the floor reads as a floor
_VIEW_ANGLE_DEG = 30.0  # VTK's default vertical field of view
_MARGIN = 1.08  # framing slack around the all-frame bounding box
_BONE_R = 0.0085  # bone tube radius / body height (1.4 cm for a 1.65 m body)
_HAND_R = 0.0030  # finger tube radius / body height
_SPHERE_SCALE = 1.6  # joint sphere radius / tube radius at that joint
_HEAD_SCALE = 3.0  # the head joint's sphere, relative to a body joint sphere
_SIDE_TOL = 0.02  # lateral offset / height a left or right limb must exceed
_BACKGROUND = (0.97, 0.97, 0.97)
# The floor drawn unlit in the colour the lit floor had: the same picture, less shading work
_FLOOR_COLOR = (212 / 255, 212 / 255, 217 / 255)
_COLORS = {  # by side: -1 right, 0 centre, +1 left (the character's own left/right)
    -1: (0.84, 0.27, 0.23),
    0: (0.30, 0.32, 0.36),
    1: (0.20, 0.44, 0.82),
}
_SUPERSAMPLE = 1.5  # render this much larger per axis, then shrink (anti-aliasing) ...
_SUPERSAMPLE_PIXELS = 0.6e6  # ... unless that would render more pixels than this (one 480x480 view
# is supersampled; several views are not, so N samples cost about one)
# Polygons per tube and sphere, body and fingers apart: the CPU renderer's cost is the geometry,
# not the pixels, and a finger is 2-4 pixels wide (the measurements: docs/speed.md)
_TUBE_SIDES = {"body": 10, "hand": 5}
_SPHERE_RES = {"body": (10, 6), "hand": (6, 4)}  # (theta, phi)
# Bones without caps (both ends lie inside a joint sphere of at least 1.6x the bone's radius, so a
# cap is never seen) and back faces culled (every mesh is closed up to those ends and seen from
# outside): fewer triangles, the same pictures (tests/outputs/test_render.py)
_BONE_CAPS = False
_CULL_BACK_FACES = True
_LIGHTING = "three lights"  # ~10 % cheaper than "light_kit" on llvmpipe, looks the same
_X264_CRF = 20  # libx264's constant rate factor: crisp lines, small files (imageio-ffmpeg's quality 6)
# x264's "ultrafast" preset with three of "superfast"'s tools put back (CABAC, adaptive quantisation,
# B-frames; Main profile, which every browser plays): superfast's files and quality for less CPU
_X264_PRESET = "ultrafast"
_X264_PARAMS = "cabac=1:aq-mode=1:bframes=3"
# One encoding thread per file: a render runs one encoder per video, so x264's own frame threads
# would only add synchronisation
_X264_THREADS = 1


class SpeechTrackError(UserError, RuntimeError):
    """The speech file given for a video cannot be read (ffmpeg says why)."""


# ----------------------------------------------------------------------------- input checks


def _check_positions(positions, name: str = "positions", ndim: int = 3) -> np.ndarray:
    arr = np.asarray(positions, dtype=np.float64)
    want = "(T, J, 3)" if ndim == 3 else "(J, 3)"
    if arr.ndim != ndim or arr.shape[-1] != 3 or arr.shape[-2] < 2 or (ndim == 3 and arr.shape[0] < 1):
        raise ValueError(f"{name} must be {want} with J >= 2, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def _check_parents(parents, n_joints: int) -> np.ndarray:
    par = np.asarray(parents, dtype=np.int64).reshape(-1)
    if par.shape != (n_joints,):
        raise ValueError(f"parents must be ({n_joints},) to match the positions, got {np.shape(parents)}")
    for j, p in enumerate(par):
        if (p == -1) != (j == 0) or p >= j:
            raise ValueError(f"parents[{j}] = {p}: the root must be joint 0 and parents must precede children")
    return par


def _check_size(size) -> tuple[int, int]:
    w, h = (int(s) for s in size)
    if w < 64 or h < 64 or w % 2 or h % 2:
        raise ValueError(f"size must be two even numbers >= 64 (H.264 yuv420p), got {size}")
    return w, h


def _check_fps(fps) -> float:
    if not (isinstance(fps, (int, float)) and fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    return float(fps)


# ----------------------------------------------------------------------------- skeleton analysis


@dataclass(frozen=True)
class _Style:
    """Per-joint drawing attributes, fixed for the whole clip."""

    tube_r: np.ndarray  # (J,) tube radius at each joint (the bone ends taper between them)
    sphere_r: np.ndarray  # (J,) joint sphere radius
    rgb: np.ndarray  # (J, 3) uint8
    hand: np.ndarray | None = None  # (J,) bool: finger joints, drawn thin and with fewer polygons


def _children(parents: np.ndarray) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[p].append(j)
    return kids


def _subtrees(parents: np.ndarray) -> list[list[int]]:
    """Per joint its subtree (itself and all descendants)."""
    sub = [[j] for j in range(len(parents))]
    for j in range(len(parents) - 1, 0, -1):  # children come after parents: bottom-up pass
        sub[parents[j]].extend(sub[j])
    return sub


def facing_direction(positions: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """Unit horizontal (XZ) vector the character faces, from all frames: (3,).

    The toes are the leaf joints in the lowest 15 % of the body; each points forward of its parent
    (the foot). Falls back to +Z (the BVH rest-pose convention of SeG and GENEA) when there are no
    such leaves or they give no clear direction.
    """
    pos = _check_positions(positions)
    par = _check_parents(parents, pos.shape[1])
    kids = _children(par)
    y = pos[..., 1]
    lo, hi = y.min(), y.max()
    mean_y = y.mean(axis=0)
    toes = [j for j in range(len(par)) if not kids[j] and mean_y[j] < lo + 0.15 * (hi - lo)]
    fallback = np.array([0.0, 0.0, 1.0])
    if not toes:
        return fallback
    v = (pos[:, toes] - pos[:, par[toes]]).mean(axis=(0, 1))
    v[1] = 0.0
    n = np.linalg.norm(v)
    if n < 1e-3 * max(hi - lo, 1e-9):
        return fallback
    return v / n


def _style(pos: np.ndarray, par: np.ndarray, forward: np.ndarray) -> _Style:
    """Radii and colours for one skeleton, from the motion (T, J, 3) itself: no joint names needed."""
    J = len(par)
    kids = _children(par)
    sub = _subtrees(par)
    height = max(float(np.ptp(pos[..., 1])), 1e-6)
    bone_len = np.zeros(J)
    bone_len[1:] = np.linalg.norm(pos[:, 1:] - pos[:, par[1:]], axis=-1).mean(axis=0)
    # Hands: the subtree below a joint with >= 3 children, when every bone in it is short
    # (a wrist with its fingers; not the hips or the chest, whose subtrees hold long limbs).
    hand = np.zeros(J, dtype=bool)
    for j in range(J):
        below = sub[j][1:]
        if len(kids[j]) >= 3 and below and bone_len[below].max() < 0.12 * height:
            hand[below] = True
    tube_r = np.where(hand, _HAND_R, _BONE_R) * height
    sphere_r = tube_r * _SPHERE_SCALE
    # Side, decided at each branching joint b and inherited by whole subtrees (so a hand crossing
    # the midline keeps its colour): the signal of a child subtree is the mean lateral offset from b
    # of its first two chain levels (the child and its children: upper legs, shoulder and upper arm;
    # the deeper joints wander). The most negative and most positive children form the pair, when
    # both are clearly off the midline; every other child (spine, neck, props) is centre.
    lateral = np.cross([0.0, 1.0, 0.0], forward)  # the character's left
    side = np.zeros(J, dtype=int)
    for b in range(J):
        if len(kids[b]) < 2 or side[b] != 0:
            continue
        signal = []
        for c in kids[b]:
            near = [c] + kids[c]
            signal.append(float(((pos[:, near] - pos[:, b : b + 1]) @ lateral).mean()))
        lo_i, hi_i = int(np.argmin(signal)), int(np.argmax(signal))
        if signal[lo_i] < -_SIDE_TOL * height and signal[hi_i] > _SIDE_TOL * height:
            side[kids[b][lo_i]], side[kids[b][hi_i]] = -1, 1
    for j in range(1, J):
        if side[j] == 0:
            side[j] = side[par[j]]
    # Head: the highest centre leaf.
    centre_leaves = [j for j in range(J) if not kids[j] and side[j] == 0 and not hand[j]]
    if centre_leaves:
        head = max(centre_leaves, key=lambda j: pos[:, j, 1].mean())
        if pos[:, head, 1].mean() > pos[..., 1].min() + 0.7 * height:
            sphere_r[head] = _BONE_R * height * _SPHERE_SCALE * _HEAD_SCALE
    rgb = (np.array([_COLORS[s] for s in side]) * 255).astype(np.uint8)
    return _Style(tube_r=tube_r, sphere_r=sphere_r, rgb=rgb, hand=hand)


# ----------------------------------------------------------------------------- camera


@dataclass(frozen=True)
class _Camera:
    position: np.ndarray
    focal_point: np.ndarray
    view_up: np.ndarray
    floor_y: float
    floor_center: np.ndarray
    floor_size: float


def _camera(all_pos: np.ndarray, forward: np.ndarray, aspect: float, pad: float, top_room: float) -> _Camera:
    """A fixed perspective camera in front of the body that keeps every point of every frame in
    view. all_pos: (N, 3) all joint positions; aspect = width / height of one view; pad: extra
    room around the body (sphere and tube radii); top_room: free space above the body for text,
    as a fraction of the body height."""
    lo = all_pos.min(axis=0) - pad
    hi = all_pos.max(axis=0) + pad
    floor_y = float(lo[1] + pad * 0.5)
    height = float(hi[1] - lo[1])
    hi[1] += top_room * (hi[1] - lo[1])
    centre = (lo + hi) / 2
    up = np.array([0.0, 1.0, 0.0])
    el = math.radians(_ELEVATION_DEG)
    view_dir = -(math.cos(el) * forward + math.sin(el) * up)  # from the camera into the scene
    right = np.cross(view_dir, up)
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, view_dir)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    rel = corners - centre
    tan_v = math.tan(math.radians(_VIEW_ANGLE_DEG) / 2)
    tan_h = tan_v * aspect
    # A point at depth d in front of the camera is in view when |p.up| <= d tan_v and
    # |p.right| <= d tan_h, with d = D + p.view_dir for a camera at distance D from the centre.
    depth = rel @ view_dir
    need = np.maximum(np.abs(rel @ cam_up) * _MARGIN / tan_v, np.abs(rel @ right) * _MARGIN / tan_h) - depth
    dist = float(need.max())
    position = centre - view_dir * dist
    extent = float(max(hi[0] - lo[0], hi[2] - lo[2]))
    return _Camera(
        position=position,
        focal_point=centre,
        view_up=cam_up,
        floor_y=floor_y,
        floor_center=np.array([centre[0], 0.0, centre[2]]),
        floor_size=extent + 1.2 * height,
    )


# ----------------------------------------------------------------------------- the scene


def _floor(cam: _Camera, forward: np.ndarray):
    """A square under the feet, its edges square to the facing direction."""
    import pyvista as pv

    lateral = np.cross([0.0, 1.0, 0.0], forward)
    c = np.array([cam.floor_center[0], cam.floor_y, cam.floor_center[2]])
    h = cam.floor_size / 2
    corners = [c + h * (a * forward + b * lateral) for a, b in ((-1, -1), (-1, 1), (1, 1), (1, -1))]
    return pv.PolyData(np.array(corners), faces=[4, 0, 1, 2, 3])


def _add_text(renderer, text: str, font_px: int) -> None:
    """Black text centred at the top of a view, ``font_px`` pixels high (no automatic scaling)."""
    import vtk

    actor = vtk.vtkTextActor()
    actor.SetInput(text)
    prop = actor.GetTextProperty()
    prop.SetFontSize(font_px)
    prop.SetColor(0.0, 0.0, 0.0)
    prop.SetJustificationToCentered()
    prop.SetVerticalJustificationToTop()
    coord = actor.GetPositionCoordinate()
    coord.SetCoordinateSystemToNormalizedViewport()
    coord.SetValue(0.5, 0.975)
    renderer.AddViewProp(actor)


_EYE3 = np.eye(3)


def _template(source, turn_to_x: bool = False):
    """(points (n, 3), normals (n, 3), cells) of a VTK source, cells as (each cell's first entry in
    the connectivity, its size, the connectivity); ``turn_to_x``: a cylinder along y turned to lie
    along x (VTK's RotateZ(-90))."""
    from vtkmodules.util.numpy_support import vtk_to_numpy

    source.Update()
    out = source.GetOutput()
    pts = vtk_to_numpy(out.GetPoints().GetData()).astype(np.float64)
    nrm = vtk_to_numpy(out.GetPointData().GetNormals()).astype(np.float64)
    offsets = vtk_to_numpy(out.GetPolys().GetOffsetsArray()).astype(np.int64)
    conn = vtk_to_numpy(out.GetPolys().GetConnectivityArray()).astype(np.int64)
    if turn_to_x:  # (x, y, z) -> (y, -x, z)
        pts, nrm = pts[:, [1, 0, 2]] * [1, -1, 1], nrm[:, [1, 0, 2]] * [1, -1, 1]
    return pts, nrm, (offsets[:-1], np.diff(offsets), conn)


def _instances(cells, n_points: int, count: int, start: int) -> np.ndarray:
    """``count`` copies of a template's cells in VTK's flat layout [size, ids..., size, ids...],
    copy i's point ids shifted by start + i n_points."""
    first, sizes, conn = cells
    ids = conn[None, :] + (start + n_points * np.arange(count))[:, None]
    return np.insert(ids, first, sizes, axis=1).ravel()


class _SkeletonActor:
    """Bones and joints of one skeleton as one triangle mesh, drawn in one call: a sphere per joint
    and an open cylinder per bone (placed at the bone's middle, turned along it, scaled to its length
    and radius), the body and the fingers at their own level of detail. ``set_pose`` writes the new
    vertex positions and the bones' normals into the mesh's arrays (a few vectorised products,
    0.2 ms); nothing else is rebuilt. A bone is turned as VTK turns a glyph (a half turn about the
    bisector of x and the bone; tested against ``vtkGlyph3D``), so the mesh is what the instanced
    ``vtkGlyph3DMapper`` draws (1-5 pixels of 20 frames differ by more than 16 levels), in one draw
    call instead of one per part with instance matrices rebuilt every frame (docs/speed.md)."""

    def __init__(self, plotter, pose: np.ndarray, parents: np.ndarray, style: _Style):
        import pyvista as pv
        import vtk

        J = len(parents)
        hand = np.zeros(J, dtype=bool) if style.hand is None else np.asarray(style.hand, dtype=bool)
        points, normals, colours, cells = [], [], [], []
        # per part: (joint ids, the sphere template scaled to each joint, its points in the mesh) and
        # (its bones in the arrays of all bones, the cylinder template's points and normals, its points in the mesh)
        self._joints, self._bones, child = [], [], []
        n = 0
        for part, joints in (("body", ~hand), ("hand", hand)):
            idx = np.flatnonzero(joints)
            if len(idx) == 0:
                continue
            sphere = vtk.vtkSphereSource()
            sphere.SetRadius(1.0)
            sphere.SetThetaResolution(_SPHERE_RES[part][0])
            sphere.SetPhiResolution(_SPHERE_RES[part][1])
            p, q, c = _template(sphere)
            self._joints.append((idx, style.sphere_r[idx][:, None, None] * p, slice(n, n + len(idx) * len(p))))
            points.append(np.zeros((len(idx) * len(p), 3)))
            normals.append(np.tile(q, (len(idx), 1)))  # a sphere's normals do not turn
            colours.append(np.repeat(style.rgb[idx], len(p), axis=0))
            cells.append(_instances(c, len(p), len(idx), n))
            n += len(idx) * len(p)
            bones = np.flatnonzero(joints[1:]) + 1  # a bone belongs to the part of its child joint
            if len(bones):
                cyl = vtk.vtkCylinderSource()  # unit height along y, radius 1, turned along x
                cyl.SetResolution(_TUBE_SIDES[part])
                cyl.SetRadius(1.0)
                cyl.SetHeight(1.0)
                cyl.SetCapping(_BONE_CAPS)
                p, q, c = _template(cyl, turn_to_x=True)
                first = len(child)  # this part's bones in the arrays of all bones
                child.extend(bones.tolist())
                self._bones.append((slice(first, len(child)), p, q, slice(n, n + len(bones) * len(p))))
                points.append(np.zeros((len(bones) * len(p), 3)))
                normals.append(np.zeros((len(bones) * len(p), 3)))
                colours.append(np.repeat(style.rgb[bones], len(p), axis=0))
                cells.append(_instances(c, len(p), len(bones), n))
                n += len(bones) * len(p)
        self._child = np.asarray(child, dtype=int)
        self._parent = parents[self._child]
        self._bone_r = style.tube_r[self._child]  # the child's radius: a finger bone is thin from the wrist on
        mesh = pv.PolyData(np.concatenate(points).astype(np.float32), faces=np.concatenate(cells))
        mesh.point_data["Normals"] = np.concatenate(normals).astype(np.float32)
        mesh.GetPointData().SetActiveNormals("Normals")
        mesh.point_data["rgb"] = np.concatenate(colours).astype(np.uint8)
        self._points, self._points_vtk = self._view(mesh.GetPoints().GetData())
        self._normals, self._normals_vtk = self._view(mesh.GetPointData().GetNormals())
        mapper = vtk.vtkPolyDataMapper()
        mapper.SetInputData(mesh)
        mapper.SetScalarModeToUsePointFieldData()
        mapper.SelectColorArray("rgb")
        mapper.SetColorModeToDirectScalars()
        mapper.ScalarVisibilityOn()
        actor = vtk.vtkActor()
        actor.SetMapper(mapper)
        prop = actor.GetProperty()
        prop.SetAmbient(0.25)
        prop.SetDiffuse(0.75)
        prop.SetSpecular(0.25)
        prop.SetSpecularPower(20)
        prop.SetBackfaceCulling(_CULL_BACK_FACES)
        plotter.renderer.AddActor(actor)
        self.mesh = mesh
        self.set_pose(pose)

    @staticmethod
    def _view(array):
        from vtkmodules.util.numpy_support import vtk_to_numpy

        return vtk_to_numpy(array), array

    def set_pose(self, pose: np.ndarray) -> None:
        """Move the joint spheres and bone cylinders to joint positions ``pose`` (J, 3) in cm."""
        pose = np.asarray(pose, dtype=np.float64)
        for idx, shape, where in self._joints:  # shape: the sphere template scaled to each joint's radius
            np.add(pose[idx][:, None, :], shape, out=self._points[where].reshape(shape.shape), casting="same_kind")
        if self._bones:
            # every bone at once (body, then fingers): VTK's glyph turn, a half turn about the
            # bisector h = x + d / |d| of x and the bone (about y for a bone along -x), so
            # R = 2 h h^T / h.h - I (symmetric) maps x onto the bone's direction
            d = pose[self._child] - pose[self._parent]
            length = np.sqrt((d * d).sum(axis=1))
            h = d / np.maximum(length, 1e-300)[:, None]
            h[:, 0] += 1.0
            hh = (h * h).sum(axis=1)
            back = hh < 1e-12
            h[back], hh[back] = (0.0, 1.0, 0.0), 1.0
            turn = (2.0 / hh)[:, None, None] * (h[:, :, None] * h[:, None, :]) - _EYE3
            scale = np.column_stack([length, self._bone_r, self._bone_r])[:, :, None]  # length along x, radius across
            middle = pose[self._parent] + 0.5 * d
            for bones, template, normal, where in self._bones:  # vertex = middle + R diag(scale) v
                pts = np.matmul(template, scale[bones] * turn[bones])
                pts += middle[bones][:, None, :]
                self._points[where] = pts.reshape(-1, 3)
                self._normals[where] = np.matmul(normal, turn[bones]).reshape(-1, 3)
        self._points_vtk.Modified()
        self._normals_vtk.Modified()


class _Scene:
    """One off-screen plotter with ``n`` views (one skeleton each) sharing one fixed camera."""

    def __init__(
        self,
        samples: list[np.ndarray],
        parents: np.ndarray,
        size: tuple[int, int],
        shape: tuple[int, int],
        labels: list[str] | None,
        title: str | None,
    ):
        import pyvista as pv

        self.size = size
        # Anti-aliasing by supersampling: render 1.5x larger without MSAA, then box-filter down.
        # supersampling is cheaper than MSAA on the CPU renderer; pictures too big for it (8 views)
        # are drawn without
        ss = _SUPERSAMPLE if size[0] * size[1] * _SUPERSAMPLE**2 <= _SUPERSAMPLE_PIXELS else 1.0
        self.render_size = (int(round(size[0] * ss)), int(round(size[1] * ss)))
        rows, cols = shape
        all_pos = np.concatenate([s.reshape(-1, 3) for s in samples])
        forward = facing_direction(np.concatenate(samples, axis=0), parents)
        styles = [_style(s, parents, forward) for s in samples]
        pad = max(float(st.sphere_r.max()) for st in styles)
        top_room = 0.12 if (labels or title) else 0.0
        cam = _camera(all_pos, forward, aspect=(size[0] / cols) / (size[1] / rows), pad=pad, top_room=top_room)

        theme = copy.deepcopy(pv.global_theme)
        theme.multi_samples = 1
        theme.anti_aliasing = None
        self.plotter = pv.Plotter(
            off_screen=True, window_size=list(self.render_size), shape=shape, border=False, lighting=_LIGHTING, theme=theme
        )
        self.actors = []
        font = ss * max(10, min(size[0] / cols, size[1] / rows) / 20)
        view_w = self.render_size[0] / cols

        def fit(text: str) -> int:  # shrink long text to the view's width (a glyph is ~0.6 font)
            return max(6, int(min(font, 0.95 * view_w / (0.6 * max(len(text), 1)))))

        for i, (s, st) in enumerate(zip(samples, styles)):
            self.plotter.subplot(i // cols, i % cols)
            self.plotter.set_background(_BACKGROUND)
            self.plotter.add_mesh(_floor(cam, forward), color=_FLOOR_COLOR, lighting=False)
            self.actors.append(_SkeletonActor(self.plotter, s[0], parents, st))
            if labels is not None:
                _add_text(self.plotter.renderer, labels[i], fit(labels[i]))
            camera = self.plotter.camera
            camera.position = tuple(cam.position)
            camera.focal_point = tuple(cam.focal_point)
            camera.up = tuple(cam.view_up)
            camera.view_angle = _VIEW_ANGLE_DEG
            self.plotter.renderer.ResetCameraClippingRange()
            # The clipping range must hold every frame, not only the first pose.
            d = np.linalg.norm(cam.position - cam.focal_point)
            camera.clipping_range = (max(d * 0.05, 1e-3), d * 4)
        if title:
            _add_text(self.plotter.renderer, title, fit(title))
        self._window = self.plotter.ren_win
        self._window.SetOffScreenRendering(True)

    @property
    def bottom_up(self) -> bool:
        """Whether :meth:`frame` with ``bottom_up=True`` returns the picture bottom row first (as
        OpenGL reads it back) rather than top row first: only when no supersampling is shrunk."""
        return self.render_size == self.size

    def frame(self, poses: list[np.ndarray], bottom_up: bool = False) -> np.ndarray:
        """Pose every view and return the rendered picture (H, W, 3) uint8, top row first; with
        ``bottom_up`` (only when :attr:`bottom_up`), the rows as read back, bottom row first,
        without the copy that turns them (the video encoder turns them for free: ffmpeg's
        ``vflip`` only moves its line pointers)."""
        import vtk
        from vtkmodules.util.numpy_support import vtk_to_numpy

        for actor, pose in zip(self.actors, poses):
            actor.set_pose(pose)
        self._window.Render()
        w, h = self._window.GetSize()
        buf = vtk.vtkUnsignedCharArray()
        self._window.GetPixelData(0, 0, w - 1, h - 1, 0, buf, 0)  # back buffer, bottom row first
        if (w, h) != self.render_size:  # never expected; a wrong size would scramble the video
            raise RuntimeError(f"render window is {w}x{h}, expected {self.render_size}")
        img = vtk_to_numpy(buf).reshape(h, w, 3)
        if bottom_up:
            if not self.bottom_up:
                raise ValueError("bottom_up frames exist only without supersampling (Scene.bottom_up)")
            return img  # contiguous: a new buffer each frame, so a queued frame is never overwritten
        img = img[::-1]
        if self.render_size != self.size:
            img = np.asarray(Image.fromarray(img).resize(self.size, Image.Resampling.BOX))
        return np.ascontiguousarray(img)

    def close(self) -> None:
        """Close the plotter and its render window."""
        self.plotter.close()


# ----------------------------------------------------------------------------- public API


def _check_outputs(outputs: list[tuple], size: tuple[int, int]) -> None:
    """Each (path, box) of a render: an .mp4 path and a crop box inside the picture on even pixels."""
    W, H = size
    for path, box in outputs:
        if Path(path).suffix.lower() != ".mp4":
            raise ValueError(f"video path must end in .mp4, got {path}")
        x0, y0, x1, y1 = (0, 0, W, H) if box is None else box
        if min(x0, y0) < 0 or min(x1 - x0, y1 - y0) <= 0 or x1 > W or y1 > H or any(v % 2 for v in (x0, y0, x1, y1)):
            raise ValueError(f"crop {(x0, y0, x1, y1)} must lie inside the {W}x{H} picture on even pixels (YUV 4:2:0)")


def _render(samples, parents, size, shape, labels, title, outputs: list[tuple], fps: float, audio_path) -> list[Path]:
    """Every render's course: check the outputs, start the speech's track (it encodes while the
    scene is built), build the scene, draw and encode (:func:`_encode_many`); the scene is closed
    and the track stopped and removed whatever happens."""
    _check_outputs(outputs, size)
    with _speech(audio_path, samples, fps) as speech:
        scene = _Scene(samples, parents, size, shape, labels=labels, title=title)
        try:
            return _encode_many(scene, samples, outputs, fps, speech)
        finally:
            scene.close()


def _encode_many(
    scene: _Scene, samples: list[np.ndarray], outputs: list[tuple], fps: float, speech: _SpeechTrack | None
) -> list[Path]:
    """Render every frame once and stream it to several MP4s: ``outputs`` holds (path, box), box
    = (x0, y0, x1, y1) pixels of the picture to keep, or None for all of it. All files appear
    atomically, together.

    One ffmpeg process reads each drawn frame once through one pipe, converts it to YUV once and
    crops every output from it (``split`` + ``crop``), each output with its own x264 encoder
    (ffmpeg runs them in threads of their own). Against one process per video fed its own crop,
    a render of 3 samples sends and converts half the pixels and crops none in Python (measured,
    20 s of 3 samples + side by side: see the README's speed table)."""
    import contextlib
    import subprocess
    import threading

    from cgvu.speech.audio import ffmpeg_exe

    paths = [Path(p) for p, _ in outputs]  # checked by _check_outputs
    T = samples[0].shape[0]
    W, H = scene.size
    boxes = [(0, 0, W, H) if box is None else box for _, box in outputs]
    bottom_up = scene.bottom_up  # frames as read back, turned by ffmpeg's vflip
    with contextlib.ExitStack() as stack:
        cmd = [ffmpeg_exe(), "-y", "-loglevel", "error", "-nostdin"]
        cmd += ["-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{W}x{H}", "-framerate", f"{fps:g}", "-i", "pipe:0"]
        if speech is not None:
            cmd += ["-i", str(speech.path())]
        n = len(outputs)
        graph = f"[0:v]{'vflip,' if bottom_up else ''}format=yuv420p,split={n}" + "".join(f"[s{k}]" for k in range(n))
        graph += "".join(f";[s{k}]crop={x1 - x0}:{y1 - y0}:{x0}:{y0}[v{k}]" for k, (x0, y0, x1, y1) in enumerate(boxes))
        cmd += ["-filter_complex", graph]
        tmps = [stack.enter_context(atomic_path(p)) for p in paths]
        for k, tmp in enumerate(tmps):
            cmd += ["-map", f"[v{k}]", "-c:v", "libx264", "-preset", _X264_PRESET, "-crf", str(_X264_CRF)]
            cmd += ["-x264-params", _X264_PARAMS, "-threads", str(_X264_THREADS)]
            if speech is not None:  # -t cuts the video to the motion's length
                cmd += ["-map", "1:a", "-c:a", "copy", "-t", f"{T / fps:.6f}"]
            cmd += ["-movflags", "+faststart", "-f", "mp4", str(tmp)]
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        err: list[bytes] = []
        reader = threading.Thread(target=lambda: err.append(proc.stderr.read()), daemon=True)
        reader.start()
        broken = None
        try:
            with _Feeders([proc.stdin]) as feed:
                for t in range(T):
                    feed([scene.frame([s[t] for s in samples], bottom_up=bottom_up)])
            proc.stdin.close()
        except BrokenPipeError as e:  # ffmpeg stopped reading: its own message says why
            broken = e
        except BaseException:
            proc.kill()
            raise
        finally:
            with contextlib.suppress(BrokenPipeError):
                proc.stdin.close()  # (closed already unless drawing failed)
            code = proc.wait()
            reader.join()
            proc.stderr.close()
        if code != 0 or broken is not None:
            why = b"".join(err).decode(errors="replace").strip()[:600]  # the first lines name the cause
            raise RuntimeError(f"ffmpeg could not encode the videos (exit {code}): {why}") from broken
    return paths


class _SpeechTrack:
    """The speech as one AAC track of exactly ``duration_s`` (silence pads short speech, -t cuts
    long speech; apad with -shortest overshoots by a few hundred ms), for every video to copy: 4
    AAC encodes for 3 samples cost ~1 CPU s of a 20 s render. Its ffmpeg starts at once and runs
    while the scene is built, off the render's start; :meth:`path` waits for it.
    A context manager: leaving stops the encoder if it still runs and removes the file."""

    def __init__(self, audio_path, duration_s: float):
        import subprocess

        from cgvu.speech.audio import ffmpeg_exe

        if not Path(audio_path).is_file():
            raise FileNotFoundError(f"audio file not found: {audio_path}")
        self._source = audio_path
        self._folder = tempfile.TemporaryDirectory()
        self._out = Path(self._folder.name) / "speech.m4a"
        cmd = [ffmpeg_exe(), "-y", "-loglevel", "error", "-nostdin", "-i", str(audio_path), "-vn", "-af", "apad"]
        cmd += ["-t", f"{duration_s:.6f}", "-c:a", "aac", str(self._out)]
        try:
            self._proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        except BaseException:
            self._folder.cleanup()
            raise

    def path(self) -> Path:
        """Wait for ffmpeg and return the encoded speech track; raises SpeechTrackError when ffmpeg failed."""
        _, err = self._proc.communicate()
        if self._proc.returncode != 0:
            why = err.decode(errors="replace").strip()[-400:]
            raise SpeechTrackError(f"ffmpeg could not read the speech {self._source}: {why}")
        return self._out

    def __enter__(self) -> _SpeechTrack:
        return self

    def __exit__(self, *exc) -> None:
        if self._proc.poll() is None:
            self._proc.kill()
        self._proc.wait()
        self._proc.stderr.close()
        self._folder.cleanup()


def _speech(audio_path, samples: list[np.ndarray], fps: float):
    """A started :class:`_SpeechTrack` as long as the motion, or a context of None without speech."""
    import contextlib

    return contextlib.nullcontext() if audio_path is None else _SpeechTrack(audio_path, samples[0].shape[0] / fps)


class _Feeders:
    """One thread per pipe (an object with ``write``, ffmpeg's stdin), each with a short queue, so
    the next frame is drawn while ffmpeg reads the last one: a frame (0.4-1.5 MB) does not fit the
    64 KB pipe, and writing it from the drawing thread would make drawing and encoding take turns
    instead of overlapping. An error in any writer is raised in the drawing thread."""

    def __init__(self, writers, depth: int = 3):
        import queue
        import threading

        self._queues = [queue.Queue(maxsize=depth) for _ in writers]
        self._errors: list[BaseException] = []
        self._threads = [threading.Thread(target=self._run, args=(w, q), daemon=True) for w, q in zip(writers, self._queues)]

    def _run(self, writer, q) -> None:
        while True:
            img = q.get()
            if img is None:
                return
            if self._errors:
                continue  # drain after a failure elsewhere
            try:
                writer.write(img)
            except BaseException as e:  # noqa: BLE001 - re-raised in the drawing thread
                self._errors.append(e)

    def __enter__(self):
        for t in self._threads:
            t.start()
        return self

    def __call__(self, images: list[np.ndarray]) -> None:
        if self._errors:
            raise self._errors[0]
        for q, img in zip(self._queues, images):
            q.put(img)

    def __exit__(self, *exc) -> None:
        for q in self._queues:
            q.put(None)
        for t in self._threads:
            t.join()
        if self._errors and exc[0] is None:
            raise self._errors[0]


def _check_views(positions_list, parents, fps, labels, cell_size):
    """The checked inputs of a several-view render (:func:`render_samples`, :func:`render_side_by_side`):
    samples, parents, fps, one label per sample, (cell width, height), (rows, cols)."""
    samples = [_check_positions(p, name=f"positions_list[{i}]") for i, p in enumerate(positions_list)]
    layout = side_by_side_layout(len(samples))
    if len({s.shape for s in samples}) != 1:
        raise ValueError(f"all samples must have the same (T, J, 3) shape, got {[s.shape for s in samples]}")
    par = _check_parents(parents, samples[0].shape[1])
    labels = [f"sample {i + 1}" for i in range(len(samples))] if labels is None else [str(x) for x in labels]
    if len(labels) != len(samples):
        raise ValueError(f"need one label per sample ({len(samples)}), got {len(labels)}")
    return samples, par, _check_fps(fps), labels, _check_size(cell_size), layout


def render_samples(
    positions_list,
    parents: np.ndarray,
    paths,
    side_by_side_path=None,
    fps: float = 20,
    audio_path=None,
    labels: list[str] | None = None,
    cell_size=(320, 400),
) -> list[Path]:
    """One MP4 per sample (``paths``) and optionally the side-by-side MP4 of all of them, from a
    single rendering pass: every frame is drawn once as the side-by-side picture and each sample's
    video is its cell of it, so N samples cost one N-view render instead of 2N single renders.
    Same camera, framing and labels as :func:`render_side_by_side`."""
    samples, par, fps, labels, (cw, ch), (rows, cols) = _check_views(positions_list, parents, fps, labels, cell_size)
    if len(paths) != len(samples):
        raise ValueError(f"need one video path per sample ({len(samples)}), got {len(paths)}")
    outputs = [(p, ((i % cols) * cw, (i // cols) * ch, (i % cols + 1) * cw, (i // cols + 1) * ch)) for i, p in enumerate(paths)]
    if side_by_side_path is not None:
        outputs.append((side_by_side_path, None))
    return _render(samples, par, (cw * cols, ch * rows), (rows, cols), labels, None, outputs, fps, audio_path)


def render_video(
    positions: np.ndarray, parents: np.ndarray, path, fps: float = 20, audio_path=None, title: str | None = None, size=(480, 480)
) -> Path:
    """MP4 of one skeleton seen from the front, with a fixed camera.

    positions: (T, J, 3), Y up (cm in our data); parents: (J,), -1 for the root.
    fps: frames per second of ``positions``; audio_path: speech to mux in (any format ffmpeg
    reads; AAC in the MP4, padded with silence or cut to the motion's length); title: text at the
    top; size: (width, height) in pixels, even. Returns ``path``.
    """
    pos = _check_positions(positions)
    par = _check_parents(parents, pos.shape[1])
    fps = _check_fps(fps)
    return _render([pos], par, _check_size(size), (1, 1), None, title, [(path, None)], fps, audio_path)[0]


def side_by_side_layout(n: int) -> tuple[int, int]:
    """(rows, cols) used for ``n`` samples: one row up to 4, two rows for 5..8."""
    if not 1 <= n <= MAX_SAMPLES:
        raise ValueError(f"need 1..{MAX_SAMPLES} samples, got {n}")
    rows = 1 if n <= 4 else 2
    return rows, math.ceil(n / rows)


def render_side_by_side(
    positions_list,
    parents: np.ndarray,
    path,
    fps: float = 20,
    audio_path=None,
    labels: list[str] | None = None,
    cell_size=(320, 400),
) -> Path:
    """MP4 of several samples of the same speech, one view each, all under one fixed camera.

    positions_list: 1..8 arrays (T, J, 3) of the same T and J (or one array (S, T, J, 3));
    labels: one per sample, default "sample 1", "sample 2", ...; cell_size: (width, height) of one
    view in pixels (the video is cols x rows of them: one row up to 4 samples, two rows for 5..8).
    The other arguments are those of :func:`render_video`.
    """
    samples, par, fps, labels, (cw, ch), (rows, cols) = _check_views(positions_list, parents, fps, labels, cell_size)
    return _render(samples, par, (cw * cols, ch * rows), (rows, cols), labels, None, [(path, None)], fps, audio_path)[0]


def render_frame_png(positions: np.ndarray, parents: np.ndarray, path, size=(480, 480), title: str | None = None) -> Path:
    """PNG of one pose (J, 3), drawn and framed as one frame of :func:`render_video`."""
    import imageio.v3 as iio

    pos = _check_positions(positions, ndim=2)[None]  # (1, J, 3)
    par = _check_parents(parents, pos.shape[1])
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"picture path must end in .png, got {path}")
    scene = _Scene([pos], par, _check_size(size), (1, 1), labels=None, title=title)
    try:
        img = scene.frame([pos[0]])
    finally:
        scene.close()
    with atomic_path(path) as tmp:
        iio.imwrite(tmp, img, extension=".png")
    return path
