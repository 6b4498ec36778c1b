"""A result drawn by MuJoCo's offscreen renderer (``pvfc animate --renderer mujoco``).

Each frame puts the scenario's MuJoCo model (:func:`pvfc.plants.mjcf.generate_mjcf`,
the same model ``plant.type: mujoco`` simulates) into the result's logged pose: the
object's free joint from ``object_x``, ``object_y``, ``object_phi``; each robot's pin
from ``robot_theta − object_phi``; the castors from ``robot_beta``. The wheels' spin is
not a result variable, so the wheels are drawn unturned. ``mj_kinematics`` places the
bodies and :class:`mujoco.Renderer` draws them from a camera over the run's extent.

Rendering needs an OpenGL platform without a display: EGL (``MUJOCO_GL=egl``, the
default chosen here) or OSMesa (``MUJOCO_GL=osmesa``). Where neither works,
:func:`render_mujoco` raises :class:`RendererUnavailableError` with MuJoCo's own message,
and the CLI falls back to the matplotlib animation, saying so.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pvfc.viz.frames import frame_indices, write_video


class RendererUnavailableError(RuntimeError):
    """MuJoCo's offscreen renderer cannot start here (no EGL/OSMesa, or no mujoco)."""


def _model(result):
    # start-up time: the model's build imports JAX, needed only when rendering
    from pvfc.plants.mjcf import generate_mjcf
    from pvfc.scenarios import build as sb  # start-up time, as above

    s = result.scenario
    built = sb.build(s)
    xml = generate_mjcf(
        built.robots, sb.build_payload(s), options=sb.mjcf_options(s),
        plant_options=built.loop.plant.model.options, shape=s.payload.type, name=s.name,
    )  # fmt: skip
    return xml


def pose(m, data, d, k: int) -> None:
    """Put MuJoCo's model into sample ``k`` of a result and place its bodies.

    Parameters
    ----------
    m : mujoco.MjModel
        The scenario's model (:func:`pvfc.plants.mjcf.generate_mjcf`).
    data : mujoco.MjData
        Its data; ``qpos`` is set and ``mj_kinematics`` run.
    d : mapping
        The result's variables (``Result.data``).
    k : int
        The sample.
    """
    import mujoco  # start-up time: only rendering needs it

    from pvfc.plants.mjcf import yaw_quat  # start-up time, as above

    adr = {m.joint(j).name: int(m.jnt_qposadr[j]) for j in range(m.njnt)}
    z0 = float(m.body_pos[m.body("object").id][2])
    phi = float(d["object_phi"][k])
    q = adr["object"]
    data.qpos[q : q + 7] = [d["object_x"][k], d["object_y"][k], z0, *yaw_quat(phi)]
    for i in range(d["robot_x"].shape[1]):
        r = f"robot{i + 1}"
        q = adr[f"{r}_pin"]
        data.qpos[q : q + 4] = yaw_quat(float(d["robot_theta"][k, i]) - phi)
        if f"{r}_castor" in adr:
            data.qpos[adr[f"{r}_castor"]] = d["robot_beta"][k, i]
    mujoco.mj_kinematics(m, data)


def render_mujoco(
    result,
    path,
    fps: int = 20,
    speedup: float = 4.0,
    max_frames: int | None = None,
    width: int = 640,
    height: int = 480,
) -> Path:
    """Render ``result`` with MuJoCo to ``path`` (``.gif`` or ``.mp4``), atomically.

    Parameters
    ----------
    result
        A :class:`~pvfc.sim.result.Result` (at least 2 samples) with its scenario.
    path
        Target file; its suffix picks the format.
    fps
        Frames per second of the video.
    speedup
        Simulated seconds per video second.
    max_frames
        Cap on the number of frames.
    width, height
        Frame size in pixels (at most MuJoCo's offscreen buffer, 640 × 480 by default
        in the generated model).

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    RendererUnavailableError
        MuJoCo cannot render offscreen here.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".gif", ".mp4"):
        raise ValueError(f"animation path must end in .gif or .mp4, got {path.name!r}")
    t, d = result.time, result.data
    if len(t) < 2:
        raise ValueError("the result has fewer than 2 samples: nothing to animate")
    # the GL platform is chosen when mujoco is imported; EGL unless the user chose
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        import mujoco
    except ImportError as e:
        raise RendererUnavailableError(f"the mujoco package is not installed ({e})") from None
    m = mujoco.MjModel.from_xml_string(_model(result))
    try:
        renderer = mujoco.Renderer(m, height, width)
    except Exception as e:  # MuJoCo raises several kinds for a missing GL platform
        raise RendererUnavailableError(
            f"MuJoCo's offscreen renderer does not start (MUJOCO_GL="
            f"{os.environ.get('MUJOCO_GL')}): {type(e).__name__}: {e}"
        ) from None
    data = mujoco.MjData(m)
    xs = np.concatenate([d["object_x"], d["robot_x"].ravel()])
    ys = np.concatenate([d["object_y"], d["robot_y"].ravel()])
    ok = np.isfinite(xs) & np.isfinite(ys)
    centre = np.array([np.mean([xs[ok].min(), xs[ok].max()]),
                       np.mean([ys[ok].min(), ys[ok].max()]), 0.0])  # fmt: skip
    extent = max(float(np.ptp(xs[ok])), float(np.ptp(ys[ok])), 1.0)
    cam = mujoco.MjvCamera()
    cam.lookat[:] = centre
    cam.distance = 1.1 * extent + 0.8
    cam.elevation = -60.0
    cam.azimuth = 90.0
    frames = []
    try:
        for k in frame_indices(t, fps, speedup, max_frames):
            if not np.isfinite(d["object_x"][k]):
                break  # a diverged run's last samples
            pose(m, data, d, k)
            renderer.update_scene(data, camera=cam)
            frames.append(renderer.render().copy())
    finally:
        renderer.close()
    if not frames:
        raise ValueError("the result has no finite sample to draw")
    return write_video(path, frames, fps)
