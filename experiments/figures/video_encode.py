"""Encoding a video of RGB frames: mp4 (H.264) through imageio-ffmpeg or an ffmpeg on PATH, else an animated
GIF (Pillow) with the PNG frames beside it, and the text overlay on a frame.

Apart from `experiments.figures.video` (rendering: OpenGL, the MJCF copy with the scenario's ground, the camera)
because it needs neither MuJoCo nor a trajectory: any frame source can be written with `write_video`.
"""
from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path
from typing import Iterable

import numpy as np

from experiments.progress import Progress, say


def overlay_text(img: np.ndarray, text: str) -> np.ndarray:
    """Write `text` at the top left of an RGB frame (Pillow's default font)."""
    from PIL import Image, ImageDraw

    im = Image.fromarray(img)
    dr = ImageDraw.Draw(im)
    dr.rectangle([0, 0, 8 + 7 * max(len(s) for s in text.splitlines()), 6 + 14 * len(text.splitlines())],
                 fill=(255, 255, 255))
    dr.multiline_text((4, 3), text, fill=(0, 0, 0), spacing=2)
    return np.asarray(im)


def _ffmpeg_writer(exe: str, tmp: Path, fps: float, size: tuple[int, int]):
    """A generator taking RGB frames (bytes of (h, w, 3) uint8) into an ffmpeg on PATH, with the
    protocol of `imageio_ffmpeg.write_frames` (send(None) starts it, close() finishes the file)."""
    w, h = size
    cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
           "-r", f"{fps:g}", "-i", "-", "-an", "-vcodec", "libx264", "-pix_fmt", "yuv420p",
           "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-crf", "20", "-movflags", "+faststart", str(tmp)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        while True:
            img = yield
            proc.stdin.write(img)
    except GeneratorExit:
        proc.stdin.close()
        err = proc.stderr.read().decode(errors="replace")
        if proc.wait() != 0:
            raise RuntimeError(f"ffmpeg failed ({exe}): {err.strip()[-2000:]}")


def encoder() -> str:
    """'imageio' (imageio-ffmpeg), 'ffmpeg' (on PATH) or 'gif' (no mp4 encoder)."""
    try:
        import imageio_ffmpeg  # noqa: F401
        return "imageio"
    except ImportError:
        pass
    return "ffmpeg" if shutil.which("ffmpeg") else "gif"


def write_video(frames: Iterable[np.ndarray], path: str | Path, fps: float, size: tuple[int, int],
                n_frames: int | None = None, progress: Progress = say, every: int = 50) -> Path:
    """Encode RGB frames (height, width, 3) uint8 to `path`; returns the file written.

    mp4 (H.264, yuv420p) through imageio-ffmpeg or ffmpeg; a .gif path, or no encoder, gives an
    animated GIF (Pillow) and the frames as PNGs in `<stem>_frames/`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    enc = "gif" if path.suffix.lower() == ".gif" else encoder()
    w, h = size
    done = 0
    t0 = time.perf_counter()

    def tick():
        if done % every == 0 or done == n_frames:
            rate = done / max(time.perf_counter() - t0, 1e-9)
            of = f"/{n_frames}" if n_frames else ""
            progress(f"  rendered {done}{of} frames ({rate:.1f} frames/s)")

    if enc == "gif":
        from PIL import Image
        if path.suffix.lower() != ".gif":
            progress(f"no mp4 encoder (pip install -e '.[video]' or install ffmpeg): writing a GIF instead of {path}")
            path = path.with_suffix(".gif")
        fdir = path.with_name(path.stem + "_frames")
        fdir.mkdir(exist_ok=True)
        ims = []
        for img in frames:
            Image.fromarray(img).save(fdir / f"frame_{done:05d}.png")
            ims.append(Image.fromarray(img).convert("P", palette=Image.Palette.ADAPTIVE))
            done += 1
            tick()
        if not ims:
            raise ValueError("no frames to write")
        ims[0].save(path, save_all=True, append_images=ims[1:], duration=round(1000 / fps), loop=0)
        progress(f"wrote {path} and {done} PNG frames in {fdir}")
        return path
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    if enc == "imageio":
        import imageio_ffmpeg
        writer = imageio_ffmpeg.write_frames(str(tmp), (w, h), fps=fps, codec="libx264", pix_fmt_out="yuv420p",
                                             quality=None, output_params=["-crf", "20", "-movflags", "+faststart"],
                                             macro_block_size=2, ffmpeg_log_level="error")
    else:
        writer = _ffmpeg_writer(shutil.which("ffmpeg"), tmp, fps, size)
    writer.send(None)  # start the encoder
    try:
        for img in frames:
            if img.shape != (h, w, 3):
                raise ValueError(f"frame {done} has shape {img.shape}, expected {(h, w, 3)}")
            writer.send(np.ascontiguousarray(img, np.uint8).tobytes())
            done += 1
            tick()
        writer.close()
    except BaseException:
        writer.close()
        tmp.unlink(missing_ok=True)
        raise
    if done == 0:
        tmp.unlink(missing_ok=True)
        raise ValueError("no frames to write")
    tmp.replace(path)
    progress(f"wrote {path} ({done} frames, {done / fps:.1f} s at {fps:g} fps, encoder {enc})")
    return path


# ---------------------------------------------------------------- trajectory -> video
