"""Video (experiments/figures/video.py): the render-only MJCF, CPU frames (OSMesa, else Mesa's EGL), encoding.

The rendering tests need a software OpenGL (`make video-deps` installs libosmesa6); they are skipped,
naming the error, only if no OpenGL context can be created at all.
"""
from __future__ import annotations

import numpy as np
import pytest

from experiments.figures import video, video_encode

W, H = 160, 120  # small frames: fast on a CPU
DIFF = 40  # per-pixel colour difference (0..255, summed over RGB) that counts as "changed"


@pytest.fixture(scope="module")
def gl():
    backend = video.setup_gl()
    try:
        fr = video.FrameRenderer(None, W, H)
    except Exception as e:  # no OpenGL context on this machine
        pytest.skip(f"no headless OpenGL ({backend}): {type(e).__name__}: {e}")
    fr.close()
    return backend


def _pose(x=0.5, hip_r=-0.4, knee_r=0.3):
    q = np.zeros(9)
    q[0], q[1], q[2] = x, 1.0, 0.1
    q[3], q[4], q[6], q[7] = hip_r, knee_r, 0.5, 1.2  # right leg forward, left leg folded back
    return q


def _mask(a, b):
    return np.abs(a.astype(int) - b.astype(int)).sum(axis=-1) > DIFF


def test_render_model_has_physics_joints_and_hfield_reproduces_terrain_heights():
    import mujoco

    from neuromech import skeleton, terrain

    h = terrain.rough(3, x_start=10.0)
    m = video.render_model(h, width=W, height=H)
    phys = skeleton.mj_model()
    assert m.nq == phys.nq == 9 and m.nbody == phys.nbody
    np.testing.assert_allclose(m.body_mass, phys.body_mass)  # same bodies, only the scene differs
    assert 'type="plane"' in skeleton.mjcf() and "hfield" not in skeleton.mjcf()  # physics MJCF untouched
    hid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "rough")
    ncol = int(m.hfield_ncol[0])
    top = m.geom_pos[hid, 2] + m.hfield_size[0, 2] * m.hfield_data[:ncol]  # row 0 (y = -half width)
    x = m.geom_pos[hid, 0] + np.linspace(-m.hfield_size[0, 0], m.hfield_size[0, 0], ncol)
    np.testing.assert_allclose(top, np.interp(x, terrain.KNOTS_X, h), atol=1e-5)
    np.testing.assert_allclose(m.hfield_data[ncol:], m.hfield_data[:ncol])  # flat across y
    assert x[0] < 10.0 + terrain.SPACING and x[-1] > 10.0 + terrain.ROUGH_LEN - terrain.SPACING
    assert video.render_model(None, width=W, height=H).nhfield == 0  # flat ground: boxes only


def test_cpu_frame_is_not_blank_and_body_shows_at_image_centre(gl):
    with video.FrameRenderer(None, W, H) as fr, video.FrameRenderer(None, W, H, show_body=False) as bg:
        img, empty = fr.frame(_pose()), bg.frame(_pose())
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    assert img.std() > 10 and len(np.unique(img.reshape(-1, 3), axis=0)) > 50  # not blank
    body = _mask(img, empty)
    assert body.mean() > 0.03  # the body covers > 3 % of the frame
    cols = np.flatnonzero(body.any(axis=0))
    rows = np.flatnonzero(body.any(axis=1))
    assert W * 0.2 < cols.mean() < W * 0.8  # the tracking camera keeps it in the middle
    assert rows.min() < H * 0.3 and rows.max() > H * 0.5  # trunk top high, feet low


def test_frames_of_different_poses_differ_and_camera_tracks_trunk(gl):
    with video.FrameRenderer(None, W, H) as fr, video.FrameRenderer(None, W, H, show_body=False) as bg:
        a, b = fr.frame(_pose()), fr.frame(_pose(hip_r=0.5, knee_r=1.4))
        far = fr.frame(_pose(x=40.0))
        ea, efar = bg.frame(_pose()), bg.frame(_pose(x=40.0))
    assert _mask(a, b).mean() > 0.005  # another leg pose, other pixels
    ca = np.argwhere(_mask(a, ea)).mean(axis=0)
    cf = np.argwhere(_mask(far, efar)).mean(axis=0)
    np.testing.assert_allclose(ca, cf, atol=2.0)  # 39.5 m further: same place in the frame


def _traj(n=12):
    from neuromech import terrain
    t = 0.02 * np.arange(1, n + 1)
    q = np.stack([_pose(x=0.5 + 3 * ti, hip_r=-0.4 + 0.1 * k) for k, ti in enumerate(t)])
    return {"t": t[None], "qpos": q[None], "v_step": np.full((1, n), 3.0), "v_tgt": np.full((1, n), 3.0),
            "done": np.zeros((1, n), bool), "label": np.array(["v3.00"]),
            "terrain": terrain.rough(0, x_start=0.0)[None], "meta": {}}


def test_video_of_stored_trajectory_has_one_frame_per_sample_at_fps(gl, tmp_path):
    if video_encode.encoder() == "gif":
        pytest.skip("no mp4 encoder (pip install -e '.[video]'); the GIF path is tested below")
    out = video.render_trajectory(_traj(), tmp_path / "run.mp4", fps=50, size=(W, H), progress=lambda m: None)
    assert out == tmp_path / "run.mp4" and out.stat().st_size > 1000
    try:
        import imageio_ffmpeg
        n, secs = imageio_ffmpeg.count_frames_and_secs(str(out))
    except ImportError:
        import subprocess
        r = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0", "-show_entries",
                            "stream=nb_read_frames", "-of", "csv=p=0", str(out)], capture_output=True, text=True)
        n, secs = int(r.stdout.strip()), 12 / 50
    assert n == 12 and abs(secs - 12 / 50) < 0.03  # 12 samples 20 ms apart -> 12 frames at 50 fps


def test_gif_fallback_writes_animation_and_png_frames(gl, tmp_path):
    from PIL import Image
    msgs = []
    out = video.render_trajectory(_traj(5), tmp_path / "run.gif", fps=50, size=(W, H), progress=msgs.append)
    assert out.suffix == ".gif"
    with Image.open(out) as im:
        assert im.n_frames == 5 and im.size == (W, H)
    assert len(list((tmp_path / "run_frames").glob("frame_*.png"))) == 5
    assert any("rendered 5/5 frames" in m for m in msgs)  # frame-count progress


def test_frame_indices_sample_fps_and_stop_half_a_second_after_fall():
    t = 0.005 * np.arange(1, 801)  # 4 s at 200 Hz
    idx = video.frame_indices(t, 50)
    np.testing.assert_allclose(np.diff(t[idx]), 0.02, atol=1e-9)
    done = t >= 1.0
    idx = video.frame_indices(t, 50, done)
    assert 1.5 - 0.02 < t[idx[-1]] <= 1.5 + 1e-9  # last frame within one frame of fall + 0.5 s


def test_backend_follows_mujoco_gl_env(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "egl")
    assert video.choose_backend() == "egl"
    monkeypatch.delenv("MUJOCO_GL")
    assert video.choose_backend() in ("egl", "osmesa")


def test_mp4_goes_through_imageio_ffmpeg_write_frames(tmp_path, monkeypatch):
    """The mp4 encoder is imageio-ffmpeg's `write_frames` generator (no hand-piped ffmpeg)."""
    import sys
    import types
    got = {"frames": [], "closed": False}

    def write_frames(path, size, **kw):
        got.update(path=path, size=size, kw=kw)
        try:
            while True:
                b = yield
                if b is not None:
                    got["frames"].append(b)
        except GeneratorExit:
            got["closed"] = True
            with open(path, "wb") as f:
                f.write(b"".join(got["frames"]))

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", types.SimpleNamespace(write_frames=write_frames))
    frames = [np.full((H, W, 3), k, np.uint8) for k in range(3)]
    out = video_encode.write_video(iter(frames), tmp_path / "x.mp4", fps=25, size=(W, H), progress=lambda m: None)
    assert out == tmp_path / "x.mp4" and out.stat().st_size == 3 * W * H * 3
    assert got["size"] == (W, H) and got["kw"]["fps"] == 25 and got["closed"] and len(got["frames"]) == 3
    assert not list(tmp_path.glob("*.tmp*"))
