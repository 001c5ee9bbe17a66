"""See the robot: headless stills and a short GIF of the Panda with ``mujoco.Renderer``.

Rendering is for understanding only — never graded, never compared by nbval. It needs an
OpenGL backend; on a headless Linux machine MuJoCo's software EGL (Mesa) works, so
``MUJOCO_GL=egl`` is chosen here when you did not set ``MUJOCO_GL`` yourself, there is no
display and libEGL is installed (if ``mujoco`` was imported first, its backend is
re-selected). On a desktop MuJoCo's default backend is left alone. Software rendering costs ~0.4 s per
640×480 frame: keep frames few and small. While grading (``DAY4_GRADING=1``) nothing renders.

Every function degrades gracefully: when no backend is available it prints one line saying
so and returns ``None``, and the notebook carries on.

Example:
    >>> from day4 import render
    >>> img = render.still(m, q)                      # (H, W, 3) uint8, or None
    >>> render.side_by_side([(q1, "folded"), (q2, "outstretched")], m)   # doctest: +SKIP
"""
from __future__ import annotations

import io
import os
import sys

def _want_egl() -> bool:
    """Headless Linux with Mesa/GPU EGL, no backend chosen by the user, not grading."""
    if "MUJOCO_GL" in os.environ or os.environ.get("DAY4_GRADING") == "1":
        return False                   # the user's choice is never overridden
    if not sys.platform.startswith("linux") or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return False                   # a desktop: MuJoCo's default (glfw, cgl, wgl) works
    import ctypes.util

    return ctypes.util.find_library("EGL") is not None


_EGL = _want_egl()
if _EGL:
    os.environ["MUJOCO_GL"] = "egl"

import mujoco
import numpy as np

if _EGL:
    # mujoco picks its GL backend when first imported; if that happened before this module
    # (MUJOCO_GL unset → glfw, which needs a display), pick again with egl.
    try:
        import importlib

        from mujoco.rendering.classic import gl_context as _gl

        if getattr(_gl, "_MUJOCO_GL", "egl") != "egl":
            importlib.reload(_gl)
    except Exception:  # an older/newer mujoco layout: render() reports what fails
        pass

WIDTH, HEIGHT = 480, 360              # stills; GIF frames default to 320×240
CAMERA = dict(azimuth=90.0, elevation=-12.0, distance=1.9, lookat=(0.3, 0.0, 0.4))  # side view: x right, z up

_renderers: dict[tuple[int, int, int], mujoco.Renderer] = {}
_unavailable: str | None = None


def _say_unavailable(exc: BaseException) -> None:
    global _unavailable
    if _unavailable is None:
        _unavailable = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        print(f"(rendering unavailable here — {_unavailable}; MUJOCO_GL="
              f"{os.environ.get('MUJOCO_GL', 'unset')}. Everything else runs without it.)")


def available() -> bool:
    """False once a renderer could not be created (the reason was printed once)."""
    return _unavailable is None


def camera(**overrides) -> mujoco.MjvCamera:
    """A free camera looking at the Panda side-on (world x to the right, z up) (overrides: azimuth, …)."""
    spec = {**CAMERA, **overrides}
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.azimuth, cam.elevation, cam.distance = spec["azimuth"], spec["elevation"], spec["distance"]
    cam.lookat[:] = spec["lookat"]
    return cam


def _renderer(m: mujoco.MjModel, width: int, height: int) -> mujoco.Renderer | None:
    global _unavailable
    if _unavailable is not None:
        return None
    if os.environ.get("DAY4_GRADING") == "1":  # renders are never graded: save the time
        if _unavailable is None:
            _unavailable = "skipped while grading"
            print("(rendering skipped while grading)")
        return None
    key = (id(m), width, height)
    if key not in _renderers:
        try:
            m.vis.global_.offwidth = max(m.vis.global_.offwidth, width)
            m.vis.global_.offheight = max(m.vis.global_.offheight, height)
            _renderers[key] = mujoco.Renderer(m, height=height, width=width)
        except Exception as exc:  # no GL backend, no display, missing library …
            _say_unavailable(exc)
            return None
    return _renderers[key]


GHOST_RGBA = (0.35, 0.75, 1.0, 0.35)   # a second pose drawn translucent over the first


def add_ghost(m: mujoco.MjModel, scene: mujoco.MjvScene, q, rgba=GHOST_RGBA) -> None:
    """Draw the arm at joint angles ``q`` into ``scene`` as a translucent copy (an overlay)."""
    dg = mujoco.MjData(m)
    q = np.asarray(q, float)
    dg.qpos[: q.size] = q
    mujoco.mj_forward(m, dg)
    first = scene.ngeom
    mujoco.mjv_addGeoms(m, dg, mujoco.MjvOption(), mujoco.MjvPerturb(),
                        mujoco.mjtCatBit.mjCAT_DYNAMIC, scene)
    for i in range(first, scene.ngeom):
        g = scene.geoms[i]
        g.rgba[:] = rgba
        g.matid = -1                   # its own colour, not the material's


def add_ellipsoid(scene: mujoco.MjvScene, center, axes, radii, rgba=(1.0, 0.55, 0.1, 0.45)) -> None:
    """An ellipsoid at ``center`` (3,) with principal directions the columns of ``axes`` (3, 3)
    and semi-axes ``radii`` (3,) m, drawn into ``scene`` (a visual marker, no physics)."""
    if scene.ngeom >= scene.maxgeom:
        return
    mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_ELLIPSOID,
                        np.asarray(radii, float), np.asarray(center, float),
                        np.asarray(axes, float).reshape(9), np.asarray(rgba, np.float32))
    scene.ngeom += 1


def render(m: mujoco.MjModel, d: mujoco.MjData, *, width: int = WIDTH, height: int = HEIGHT,
           cam: mujoco.MjvCamera | None = None, fast: bool = False, ghost=None,
           ghost_rgba=GHOST_RGBA, ellipsoids=()) -> np.ndarray | None:
    """One RGB frame (height, width, 3) uint8 of ``d``'s current state, or None without GL.

    ``mj_forward`` is *not* called here: call it (or step) first. ``fast`` drops shadows and
    floor reflections (software EGL: ~0.1 s a frame instead of ~0.6 s; use it for animations).
    ``ghost``: joint angles of a second pose drawn translucent over this one (an overlay of
    two states in one picture); ``ellipsoids``: ``(center, axes, radii[, rgba])`` tuples, see
    :func:`add_ellipsoid`.
    """
    r = _renderer(m, width, height)
    if r is None:
        return None
    try:
        r.update_scene(d, camera=cam if cam is not None else camera())
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
            r.scene.flags[flag] = 0 if fast else 1     # the renderer is shared: set both ways
        if ghost is not None:
            add_ghost(m, r.scene, ghost, ghost_rgba)
        for e in ellipsoids:
            add_ellipsoid(r.scene, *e)
        return r.render().copy()
    except Exception as exc:
        _say_unavailable(exc)
        return None


def still(m: mujoco.MjModel, q, **kwargs) -> np.ndarray | None:
    """A frame of the arm at joint angles ``q`` ((7,) arm or (nq,)), at rest; None without GL."""
    d = mujoco.MjData(m)
    q = np.asarray(q, float)
    d.qpos[: q.size] = q
    mujoco.mj_forward(m, d)
    return render(m, d, **kwargs)


def side_by_side(images, titles=(), *, figsize=None, suptitle: str = ""):
    """Show frames next to each other with matplotlib; returns (fig, axes) or None.

    ``images``: list of (H, W, 3) arrays (None entries mean rendering is unavailable).
    """
    images = list(images)
    if not images or any(im is None for im in images):
        return None
    import matplotlib.pyplot as plt

    n = len(images)
    fig, axes = plt.subplots(1, n, figsize=figsize or (4.2 * n, 3.4), squeeze=False)
    axes = axes[0]
    for i, (ax, im) in enumerate(zip(axes, images)):
        ax.imshow(im)
        ax.set_axis_off()
        if i < len(titles):
            ax.set_title(titles[i], fontsize=10)
    if suptitle:
        fig.suptitle(suptitle, fontsize=11)
    fig.tight_layout()
    return fig, axes


def project(m: mujoco.MjModel, d: mujoco.MjData, points, *, width: int = WIDTH,
            height: int = HEIGHT, cam: mujoco.MjvCamera | None = None) -> np.ndarray:
    """Pixel coordinates (u, v) of world points in a frame rendered with the same camera.

    A pinhole projection with the free camera's pose and ``m.vis.global_.fovy``: use it to
    annotate a render (joint numbers, force arrows) with matplotlib.
    """
    cam = cam if cam is not None else camera()
    az, el = np.deg2rad(cam.azimuth), np.deg2rad(cam.elevation)
    fwd = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    eye = np.asarray(cam.lookat) - cam.distance * fwd
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    f = 0.5 * height / np.tan(np.deg2rad(m.vis.global_.fovy) / 2)
    rel = np.atleast_2d(np.asarray(points, float)) - eye
    x, y, z = rel @ right, rel @ up, rel @ fwd
    return np.column_stack([width / 2 + f * x / z, height / 2 - f * y / z])


def gif(frames, path, *, fps: float = 10.0) -> bytes | None:
    """Write frames ((H, W, 3) uint8) as a looping GIF at ``path``; return its bytes or None."""
    frames = [f for f in frames if f is not None]
    if not frames:
        return None
    from PIL import Image

    imgs = [Image.fromarray(f) for f in frames]
    buf = io.BytesIO()
    imgs[0].save(buf, format="GIF", save_all=True, append_images=imgs[1:],
                 duration=int(round(1000 / fps)), loop=0)
    data = buf.getvalue()
    if path is not None:
        with open(path, "wb") as fh:
            fh.write(data)
    return data
