"""A merge you can watch: the env's top-down frames as a GIF (and an MP4 where ffmpeg is
found), each captioned with the time, the ego's speed, the policy's proposed action, the
applied one and the shield's status."""

from __future__ import annotations

import functools
import math
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib import font_manager
from PIL import Image, ImageDraw, ImageFont

CAPTION_PX = 36
FONT_PX = 14
STEP_MS = 100  # one env step is 0.1 s: the animation plays in real time
INTERVENED_COLOR, PLAIN_COLOR, TITLE_COLOR = (200, 30, 30), (30, 30, 30), (90, 90, 90)

if TYPE_CHECKING:  # the demo imports this module
    from pabal.experiments.demo import StepRecord


def caption(step: StepRecord) -> str:
    (a_p, d_p), (a_a, d_a) = step.proposed, step.applied
    return (
        f"t {step.t:4.1f} s   v {step.speed:4.1f} m/s   "
        f"proposed a {a_p:+.1f} m/s², δ {math.degrees(d_p):+5.1f}°   "
        f"applied a {a_a:+.1f} m/s², δ {math.degrees(d_a):+5.1f}°   shield: {step.status}"
    )


def frame_image(image: np.ndarray, step: StepRecord, title: str) -> Image.Image:
    """One frame: the render above a two-line caption (red while the shield intervenes)."""
    height, width = image.shape[:2]
    canvas = Image.new("RGB", (width, height + CAPTION_PX), "white")
    canvas.paste(Image.fromarray(image), (0, 0))
    draw = ImageDraw.Draw(canvas)
    font = _font()
    draw.text((6, height + 2), title, fill=TITLE_COLOR, font=font)
    color = INTERVENED_COLOR if step.intervened else PLAIN_COLOR
    draw.text((6, height + 18), caption(step), fill=color, font=font)
    return canvas


@functools.cache
def _font() -> ImageFont.FreeTypeFont:
    """matplotlib's DejaVu Sans, which has the Greek letters and units the captions use."""
    return ImageFont.truetype(font_manager.findfont("DejaVu Sans"), FONT_PX)


def write_gif(
    images: Sequence[np.ndarray],
    steps: Sequence[StepRecord],
    title: str,
    out: Path,
    width: int = 960,
) -> Path:
    """Frame i shows images[i] with steps[i]'s caption; scaled to `width` pixels to stay small."""
    frames = [f.quantize(colors=64, method=Image.Quantize.MEDIANCUT) for f in
              _frames(images, steps, title, width)]  # fmt: skip
    frames[0].save(
        out, save_all=True, append_images=frames[1:], duration=STEP_MS, loop=0, optimize=True
    )
    return out


def find_ffmpeg() -> str | None:
    """ffmpeg on PATH, else the one imageio-ffmpeg ships (dev extras), else None."""
    found = shutil.which("ffmpeg")
    if found:
        return found
    try:
        import imageio_ffmpeg
    except ImportError:
        return None
    return imageio_ffmpeg.get_ffmpeg_exe()


def write_mp4(
    images: Sequence[np.ndarray],
    steps: Sequence[StepRecord],
    title: str,
    out: Path,
    ffmpeg: str,
    width: int = 960,
) -> Path:
    """The same frames as `write_gif`, H.264 at 10 frames/s (real time) through `ffmpeg`."""
    frames = _frames(images, steps, title, width)
    w, h = frames[0].width, frames[0].height + frames[0].height % 2  # yuv420p: even sizes
    command = [
        ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
        "-s", f"{w}x{h}", "-r", f"{1000 // STEP_MS}", "-i", "-",
        "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "28", str(out),
    ]  # fmt: skip
    raw = b"".join(_padded(f, h).tobytes() for f in frames)
    done = subprocess.run(command, input=raw, capture_output=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"ffmpeg failed on {out}: {done.stderr.decode().strip()}")
    return out


def _padded(frame: Image.Image, height: int) -> Image.Image:
    if frame.height == height:
        return frame
    canvas = Image.new("RGB", (frame.width, height), "white")
    canvas.paste(frame, (0, 0))
    return canvas


def _frames(
    images: Sequence[np.ndarray], steps: Sequence[StepRecord], title: str, width: int
) -> list[Image.Image]:
    if not images or len(images) != len(steps):
        raise ValueError(f"need one step per frame, got {len(images)} frames, {len(steps)} steps")
    frames = []
    for image, step in zip(images, steps, strict=True):
        frame = frame_image(image, step, title)
        scale = width / frame.width
        frames.append(frame.resize((width, round(frame.height * scale)), Image.Resampling.LANCZOS))
    return frames


def write_animations(
    images: Sequence[np.ndarray], steps: Sequence[StepRecord], title: str, gif: Path
) -> tuple[Path, ...]:
    """The GIF, and beside it the MP4 (same name) where ffmpeg is found; the files written."""
    written = [write_gif(images, steps, title, gif)]
    ffmpeg = find_ffmpeg()
    if ffmpeg is not None:
        try:
            written.append(write_mp4(images, steps, title, gif.with_suffix(".mp4"), ffmpeg))
        except (RuntimeError, OSError) as exc:  # a broken ffmpeg costs the MP4, not the GIF
            print(f"warning: no MP4: {' '.join(str(exc).split())}", file=sys.stderr)
    return tuple(written)
