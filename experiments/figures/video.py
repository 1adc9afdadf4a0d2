"""Video of a recorded rollout: MuJoCo's offscreen renderer, a camera tracking the trunk, the terrain drawn.

    neuromech replay RESULT --video out.mp4                # via the CLI (records if needed)
    python -m experiments.figures.video RESULT out.mp4 [--rollout LABEL] [--fps 50] [--size 640x360] [--t-sim S]

The physics MJCF (`neuromech.skeleton.mjcf`) is not changed: rendering compiles a copy of its text with
the flat floor replaced by the scenario's ground (boxes where it is flat, a height field over the rough
section, drawn in another colour), a sky, a 0.5 m checker on the flat ground, and a directional light.
The left leg is drawn darker than the right. qpos is the recorded one (same joint order).

Headless OpenGL: `setup_gl()` picks MUJOCO_GL if set, else `egl` on a machine with an NVIDIA GPU, else
`osmesa` if libOSMesa is installed (`make video-deps` / `apt-get install -y libosmesa6`), else `egl`
(Mesa's software EGL). Encoding: mp4 (H.264) through imageio-ffmpeg (`pip install -e ".[video]"`, it
ships an ffmpeg binary) or an `ffmpeg` on PATH; without either, an animated GIF (Pillow) plus the PNG
frames in a folder beside it.
"""
from __future__ import annotations

import argparse
import ctypes.util
import os
import sys
from pathlib import Path

import numpy as np

from experiments.figures.video_encode import overlay_text, write_video
from experiments.progress import Progress, say

DEFAULT_FPS = 50
DEFAULT_SIZE = (640, 360)  # width, height (px)
CAM_DISTANCE = 3.2  # m
CAM_ELEVATION = -12.0  # deg
CAM_LOOKAT_Z = 0.85  # m, fixed height (the camera follows the trunk's x only)
GROUND_HALF_Y = 1.0  # m
BODY_GROUP, GROUND_GROUP = 0, 2  # geom groups: hide the body with geomgroup[0] = 0
RIGHT_RGBA_SCALE, LEFT_RGBA_SCALE = 1.0, 0.6



# ---------------------------------------------------------------- OpenGL backend
def choose_backend() -> str:
    """MUJOCO_GL if set; else egl with an NVIDIA GPU, osmesa if libOSMesa is there, else egl."""
    env = os.environ.get("MUJOCO_GL", "").strip().lower()
    if env:
        return env
    if os.path.exists("/dev/nvidia0") or ctypes.util.find_library("EGL_nvidia"):
        return "egl"
    if ctypes.util.find_library("OSMesa"):
        return "osmesa"
    return "egl"


def setup_gl(backend: str | None = None) -> str:
    """Select a headless OpenGL backend for `mujoco.Renderer`; returns its name.

    Call it before `mujoco` is imported (it sets MUJOCO_GL / PYOPENGL_PLATFORM); if mujoco is already
    imported, its GL context class is switched to the chosen backend (the renderer looks it up when
    it is created).
    """
    backend = (backend or choose_backend()).lower()
    if backend not in ("egl", "osmesa", "glfw"):
        raise ValueError(f"unknown OpenGL backend {backend!r}; use egl, osmesa or glfw")
    os.environ["MUJOCO_GL"] = backend
    if backend in ("egl", "osmesa"):
        plat = os.environ.get("PYOPENGL_PLATFORM")
        if plat and plat != backend and "OpenGL" in sys.modules:
            raise RuntimeError(f"PyOpenGL is already loaded for platform {plat!r}; cannot switch to {backend!r} "
                               f"(start a new process with MUJOCO_GL={backend} PYOPENGL_PLATFORM={backend})")
        os.environ["PYOPENGL_PLATFORM"] = backend
    if "mujoco" in sys.modules:
        from mujoco.rendering.classic import gl_context
        if backend == "osmesa":
            from mujoco.osmesa import GLContext
        elif backend == "egl":
            from mujoco.egl import GLContext
        else:
            from mujoco.glfw import GLContext
        gl_context.GLContext = GLContext
    return backend


# ---------------------------------------------------------------- the render model
def _rough_range(heights: np.ndarray) -> tuple[int, int] | None:
    """Knot indices [i0, i1] bounding the non-flat part (both ends at height 0), or None if flat."""
    nz = np.flatnonzero(np.abs(heights) > 0.0)
    if nz.size == 0:
        return None
    return max(int(nz[0]) - 1, 0), min(int(nz[-1]) + 1, heights.size - 1)


def ground_xml(heights: np.ndarray | None) -> tuple[str, str]:
    """(asset xml, worldbody xml) of the ground: `neuromech.terrain` heights at KNOTS_X, linear between
    knots (an hfield of 2 rows is exactly that), flat (h = 0) elsewhere."""
    from neuromech import terrain

    assets = ['<texture name="sky" type="skybox" builtin="gradient" rgb1=".55 .7 .9" rgb2="1 1 1" '
              'width="256" height="256"/>',
              '<texture name="grid" type="2d" builtin="checker" rgb1=".9 .9 .86" rgb2=".62 .62 .6" '
              'width="64" height="64"/>',
              '<material name="ground" texture="grid" texrepeat="1 1" texuniform="true"/>']
    geoms = []
    box = lambda name, x0, x1: (f'<geom name="{name}" type="box" pos="{(x0 + x1) / 2:.6g} 0 -0.05" '
                                f'size="{(x1 - x0) / 2:.6g} {GROUND_HALF_Y} 0.05" material="ground" '
                                f'group="{GROUND_GROUP}"/>')
    h = None if heights is None else np.asarray(heights, np.float64).reshape(-1)
    rr = None if h is None else _rough_range(h)
    if h is not None and h.size != terrain.N_KNOTS:
        raise ValueError(f"terrain has {h.size} heights, expected {terrain.N_KNOTS} (neuromech.terrain.KNOTS_X)")
    far = 1e4
    if rr is None:
        geoms.append(box("ground", -far, far))
    else:
        i0, i1 = rr
        x0, x1 = float(terrain.KNOTS_X[i0]), float(terrain.KNOTS_X[i1])
        seg = h[i0:i1 + 1]
        lo, hi = float(seg.min()), float(seg.max())
        elev = (seg - lo) / (hi - lo)
        data = " ".join(f"{v:.6f}" for v in np.concatenate([elev, elev]))  # 2 rows (y), ncol knots (x)
        assets.append(f'<hfield name="rough" nrow="2" ncol="{seg.size}" size="{(x1 - x0) / 2:.6g} '
                      f'{GROUND_HALF_Y} {hi - lo:.6g} 0.05" elevation="{data}"/>')
        geoms += [box("ground_before", -far, x0), box("ground_after", x1, far),
                  f'<geom name="rough" type="hfield" hfield="rough" pos="{(x0 + x1) / 2:.6g} 0 {lo:.6g}" '
                  f'rgba=".85 .68 .45 1" group="{GROUND_GROUP}"/>']
    return "\n    ".join(assets), "\n    ".join(geoms)


def render_mjcf(heights: np.ndarray | None = None, body=None, width: int = 1920, height: int = 1080,
                shadows: bool = True) -> str:
    """The MJCF text used for rendering only: the physics MJCF with the floor and light replaced."""
    from neuromech import skeleton
    from neuromech.body import DEFAULT

    xml = skeleton.mjcf((body or DEFAULT).seg)
    floor = [ln for ln in xml.splitlines() if 'name="floor"' in ln]
    light = [ln for ln in xml.splitlines() if "<light " in ln]
    if len(floor) != 1 or len(light) != 1 or "<worldbody>" not in xml:
        raise ValueError("neuromech.skeleton.mjcf changed shape (one floor geom, one light expected)")
    assets, ground = ground_xml(heights)
    xml = xml.replace(floor[0], "    " + ground)
    xml = xml.replace(light[0], '    <light directional="true" pos="0 -3 4" dir="0 .3 -1" diffuse=".6 .6 .6"'
                      f' castshadow="{str(shadows).lower()}"/>')
    # the ground boxes are 20 km long: fix the model extent so the clip planes (znear, zfar are in
    # units of the extent) stay at 2 cm and 100 m instead of growing with the ground
    head = (f'  <statistic extent="2" center="0 0 0.8"/>\n'
            f'  <visual><global offwidth="{width}" offheight="{height}"/><map znear="0.01" zfar="50"/>'
            f'<quality shadowsize="2048"/>'
            f'<headlight ambient=".4 .4 .4" diffuse=".5 .5 .5" specular=".1 .1 .1"/></visual>\n  <asset>\n    {assets}\n  </asset>\n  <worldbody>')
    return xml.replace("  <worldbody>", head, 1)


def render_model(heights: np.ndarray | None = None, body=None, width: int = 1920, height: int = 1080,
                 shadows: bool = True):
    """Compiled render model; checked to have the physics model's joints; left leg darker."""
    import mujoco

    from neuromech import skeleton

    m = mujoco.MjModel.from_xml_string(render_mjcf(heights, body, width, height, shadows))
    names = tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(m.njnt))
    if m.nq != skeleton.NQ or names != skeleton.JOINT_NAMES:
        raise ValueError(f"render model joints {names} differ from the physics model's {skeleton.JOINT_NAMES}")
    for g in range(m.ngeom):
        b = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g])) or ""
        if b.endswith("_l"):
            m.geom_rgba[g, :3] *= LEFT_RGBA_SCALE
    return m


class FrameRenderer:
    """Renders qpos (9,) to RGB frames (height, width, 3) uint8 with a camera following the trunk x."""

    def __init__(self, heights: np.ndarray | None = None, width: int = DEFAULT_SIZE[0],
                 height: int = DEFAULT_SIZE[1], body=None, show_body: bool = True, shadows: bool = True):
        import mujoco

        self.model = render_model(heights, body, max(width, 64), max(height, 64), shadows)
        self.data = mujoco.MjData(self.model)
        self.renderer = mujoco.Renderer(self.model, height=height, width=width)
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.cam.distance, self.cam.azimuth, self.cam.elevation = CAM_DISTANCE, 90.0, CAM_ELEVATION
        self.opt = mujoco.MjvOption()
        self.opt.geomgroup[BODY_GROUP] = 1 if show_body else 0
        self.width, self.height = width, height
        self._mj = mujoco

    def frame(self, qpos: np.ndarray, text: str | None = None) -> np.ndarray:
        self.data.qpos[:] = np.asarray(qpos, np.float64)
        self._mj.mj_kinematics(self.model, self.data)
        self.cam.lookat[:] = (float(qpos[0]), 0.0, CAM_LOOKAT_Z)
        self.renderer.update_scene(self.data, camera=self.cam, scene_option=self.opt)
        img = self.renderer.render().copy()
        return overlay_text(img, text) if text else img

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def rollout_index(d: dict, rollout: str | int | None) -> int:
    labels = [str(x) for x in d["label"]]
    if rollout is None:
        return 0
    if isinstance(rollout, int) or str(rollout).isdigit():
        r = int(rollout)
        if not 0 <= r < len(labels):
            raise ValueError(f"rollout {r} out of range 0..{len(labels) - 1}")
        return r
    if rollout not in labels:
        raise ValueError(f"no rollout {rollout!r}; the trajectory holds {labels}")
    return labels.index(rollout)


def frame_indices(t: np.ndarray, fps: float, done: np.ndarray | None = None) -> np.ndarray:
    """Sample indices for a video at `fps` (nearest recorded sample to each frame time), up to a fall
    plus 0.5 s."""
    t = np.asarray(t, np.float64)
    t_end = t[-1]
    if done is not None and np.asarray(done).any():
        t_end = min(t_end, float(t[np.asarray(done)][0]) + 0.5)
    times = np.arange(t[0], t_end + 1e-9, 1.0 / fps)
    return np.unique(np.clip(np.searchsorted(t, times - 1e-9), 0, t.size - 1))


def render_trajectory(d: dict, path: str | Path, rollout: str | int | None = None, fps: float = DEFAULT_FPS,
                      size: tuple[int, int] = DEFAULT_SIZE, progress: Progress = say) -> Path:
    """Render one rollout of a trajectory dict (`experiments.store.results.load_trajectory`) to a video file."""
    r = rollout_index(d, rollout)
    lab = str(d["label"][r])
    t = np.asarray(d["t"][r])
    idx = frame_indices(t, fps, d["done"][r] if "done" in d else None)
    heights = np.asarray(d["terrain"][r]) if "terrain" in d else None
    progress(f"rendering {lab}: {idx.size} frames at {fps:g} fps, {size[0]}x{size[1]} px "
             f"(OpenGL {os.environ.get('MUJOCO_GL', '?')})")

    def frames():
        with FrameRenderer(heights, *size) as fr:
            for i in idx:
                txt = f"{lab}  t = {t[i]:5.2f} s  x = {d['qpos'][r][i, 0]:6.2f} m"
                if "v_step" in d:
                    txt += f"\nv_step {d['v_step'][r][i]:.2f} m/s  v_tgt {d['v_tgt'][r][i]:.2f} m/s"
                yield fr.frame(d["qpos"][r][i], txt)

    return write_video(frames(), path, fps, size, n_frames=int(idx.size), progress=progress)


def replay_video(result: str | Path, path: str | Path, rollout: str | int | None = None,
                 fps: float = DEFAULT_FPS, size: tuple[int, int] = DEFAULT_SIZE, t_sim: float | None = None,
                 record: bool | None = None, progress: Progress = say) -> Path:
    """Video of a result: its trajectory.npz (recorded now if missing or stale) rendered to `path`."""
    from experiments.runs import recording
    from experiments.store import results

    res = results.result_dir(result)
    d = recording.trajectory_for(res, record=record, t_sim=t_sim, progress=progress)
    if d is None:
        raise FileNotFoundError(f"{res} has no {results.TRAJ_FILE}")
    return render_trajectory(d, path, rollout, fps, size, progress)


def _size(s: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in s.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT, got {s!r}") from None
    if not (16 <= w <= 1920 and 16 <= h <= 1080):
        raise argparse.ArgumentTypeError(f"size {w}x{h} outside 16x16 .. 1920x1080")
    return w, h


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.figures.video", description=__doc__.splitlines()[0])
    p.add_argument("result", help="a result folder (or its trajectory.npz)")
    p.add_argument("out", help="output video (.mp4; .gif for a GIF)")
    p.add_argument("--rollout", help="rollout label or index in trajectory.npz (default: the first)")
    p.add_argument("--fps", type=float, default=DEFAULT_FPS)
    p.add_argument("--size", type=_size, default=DEFAULT_SIZE, help="WIDTHxHEIGHT (default 640x360)")
    p.add_argument("--t-sim", type=float, help="record this long (s) instead of the config's t_sim")
    p.add_argument("--record", action="store_true", help="record again even if trajectory.npz is current")
    p.add_argument("--gl", choices=("egl", "osmesa", "glfw"), help="OpenGL backend (default: auto)")
    a = p.parse_args(argv)
    setup_gl(a.gl)
    src = Path(a.result)
    if src.suffix == ".npz":
        from experiments.store import results
        render_trajectory(results.load_trajectory(src), a.out, a.rollout, a.fps, a.size)
    else:
        replay_video(src, a.out, a.rollout, a.fps, a.size, a.t_sim, True if a.record else None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
