"""Rendering a run of the MuJoCo plant with MuJoCo's offscreen renderer (docs/mujoco.md
§6): the robot with its wheels and rollers, the reference path drawn on the floor, the
path travelled so far, as a GIF (Pillow) or an MP4 (imageio-ffmpeg).

Headless machines need an offscreen OpenGL: ``MUJOCO_GL=egl`` (libEGL with Mesa, the
default here when no display is set) or ``MUJOCO_GL=osmesa`` (libOSMesa).
:func:`renderer_problem` says in one line why rendering is impossible, if it is.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["RENDER_FORMATS", "render_run", "renderer_problem", "select_gl"]

RENDER_FORMATS = (".gif", ".mp4")
#: frames per second, simulated seconds per second of video, frame size (px) of
#: ``omnirobot render`` (docs/mujoco.md §6, docs/defaults.md)
DEFAULT_FPS = 20.0
DEFAULT_SPEED = 1.0
DEFAULT_SIZE = (480, 360)


def select_gl() -> str:
    """``MUJOCO_GL`` for this process: the user's value, else ``egl`` without a display
    (set before MuJoCo is imported; MuJoCo reads it then)."""
    if not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"
    return os.environ.get("MUJOCO_GL", "glfw")


def renderer_problem(width: int = 64, height: int = 48) -> str | None:
    """``None`` if MuJoCo's offscreen renderer works here, else one line saying why."""
    gl = select_gl()
    try:
        import mujoco
    except ImportError:
        return "rendering needs the MuJoCo package (pip install 'omnirobot[mujoco]')"
    try:
        model = mujoco.MjModel.from_xml_string(
            '<mujoco><worldbody><geom type="sphere" size="0.1"/></worldbody></mujoco>'
        )
        with mujoco.Renderer(model, height, width) as r:
            r.update_scene(mujoco.MjData(model))
            r.render()
    except Exception as exc:  # noqa: BLE001 - any GL failure: say it in one line
        text = " ".join(str(exc).split())[:200]
        return (
            f"MuJoCo's offscreen renderer is not available here (MUJOCO_GL={gl}: {text}); "
            "install libegl1 and libgl1-mesa-dri (MUJOCO_GL=egl) or libosmesa6 "
            "(MUJOCO_GL=osmesa), docs/mujoco.md §6"
        )
    return None


def _add_path(scene, mujoco, points: np.ndarray, rgba, width: float, z: float) -> None:
    """Capsules between consecutive ``points`` (x, y) at height ``z``, added to the
    scene (as many as it has room for)."""
    for a, b in zip(points[:-1], points[1:], strict=False):
        if scene.ngeom >= scene.maxgeom:
            return
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3),
                            np.eye(3).ravel(), np.asarray(rgba, dtype=np.float32))  # fmt: skip
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, width,
                             np.array([a[0], a[1], z]), np.array([b[0], b[1], z]))  # fmt: skip
        scene.ngeom += 1


def render_run(cfg, path: str | Path, fps: float = DEFAULT_FPS, speed: float = DEFAULT_SPEED,
               size: tuple[int, int] = DEFAULT_SIZE, progress=None) -> dict[str, Any]:  # fmt: skip
    """Run the configuration ``cfg`` (``plant.type = "mujoco"``) and write its video to
    ``path`` (``.gif`` or ``.mp4``): a frame every ``speed / fps`` simulated seconds, a
    camera looking down on the reference.  Returns what was written (frames, size, the
    run's result)."""
    select_gl()
    import mujoco

    from omnirobot.sim import engine

    path = Path(path)
    plant, controller, reference, kw = cfg.build()
    prep = engine.prepare(plant, controller, reference, engine="auto", **kw)
    session = prep.physics
    dt = prep.dt
    every = max(1, int(round(speed / (fps * dt))))
    width, height = size
    model = session.model
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    ref = np.asarray(prep.ref.q)[:, :2]
    lo, hi = ref.min(0), ref.max(0)
    centre = 0.5 * (lo + hi)
    extent = float(max(np.max(hi - lo), 0.5))
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = (centre[0], centre[1], 0.0)
    camera.distance = 1.6 * extent + 0.5
    camera.elevation = -60.0
    camera.azimuth = 90.0
    stride = max(1, ref.shape[0] // 400)
    ref_pts = ref[::stride]
    frames: list[np.ndarray] = []
    travelled: list[np.ndarray] = []
    renderer = mujoco.Renderer(model, height, width)

    def grab(k: int, s) -> None:
        if k % every:
            return
        base = s.map["free_qpos"]
        travelled.append(s.data.qpos[base : base + 2].copy())
        renderer.update_scene(s.data, camera)
        _add_path(renderer.scene, mujoco, ref_pts, (0.1, 0.6, 0.1, 1.0), 0.006, 0.001)
        if len(travelled) > 1:
            _add_path(renderer.scene, mujoco, np.array(travelled), (0.8, 0.1, 0.1, 1.0),
                      0.004, 0.002)  # fmt: skip
        frames.append(renderer.render().copy())
        if progress is not None:
            progress(len(frames))

    grab(0, session)
    session.on_period = grab
    try:
        outputs = engine.execute(prep)
    finally:
        renderer.close()
    result = engine.assemble(prep, outputs, cfg.resolved())
    if path.suffix.lower() == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:],
                       duration=int(round(1000 / fps)), loop=0)  # fmt: skip
    else:
        import imageio_ffmpeg

        writer = imageio_ffmpeg.write_frames(str(path), (width, height), fps=fps,
                                             macro_block_size=1)  # fmt: skip
        writer.send(None)
        for f in frames:
            writer.send(np.ascontiguousarray(f))
        writer.close()
    return {"frames": len(frames), "size": (width, height), "fps": fps, "speed": speed,
            "result": result}  # fmt: skip
