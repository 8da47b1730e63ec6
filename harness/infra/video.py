"""Episode videos: agentview frames with the step, the arm and the guard's interventions drawn on them, as MP4.

Codec: H.264 (yuv420p, `+faststart`) through the ffmpeg binary that the `imageio-ffmpeg` wheel ships. Checked here
with Debian's Chromium 156: H.264 and VP9 MP4s play; OpenCV's `mp4v` (MPEG-4 Part 2) is refused (MediaError 4),
and OpenCV's pip wheel has no H.264 encoder (`avc1` fails to open). H.264 is also what Safari and Firefox play.

A video is written to a temporary name and renamed when complete, so a report never links a half-written file.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

FPS = 20  # LIBERO's control frequency
VIDEO_DIR = "videos"


def video_name(stress_id: str, task_id: int, init_index: int, arm: str) -> str:
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in stress_id)
    return f"{safe}_t{task_id}_i{init_index}_{arm}.mp4"


def video_path(run_dir: str | os.PathLike[str], stress_id: str, task_id: int, init_index: int, arm: str) -> Path:
    return Path(run_dir) / VIDEO_DIR / video_name(stress_id, task_id, init_index, arm)


def annotate(frame: np.ndarray, lines: list[str]) -> np.ndarray:
    """A copy of `frame` (H x W x 3, uint8, RGB) with `lines` written on a dark band across the top.

    Drawn with Pillow (a declared dependency of the core), not OpenCV: the core's dependencies name no OpenCV, and
    the two OpenCV wheels that robosuite and lerobot bring install the same `cv2` module at different versions."""
    from PIL import Image, ImageDraw, ImageFont

    out = np.ascontiguousarray(frame, dtype=np.uint8).copy()
    h, w = out.shape[:2]
    line_h = int(round(18 * max(0.35, w / 640) / 0.4))  # 18 px at LIBERO's 256-px frames
    size = max(8, round(line_h * 0.7))
    band = min(h, 6 + line_h * len(lines))
    out[:band] = (out[:band].astype(np.uint16) * 2 // 5).astype(np.uint8)
    image = Image.fromarray(out)
    draw = ImageDraw.Draw(image)
    font = ImageFont.load_default(size=size)
    for i, text in enumerate(lines):
        draw.text((5, 4 + line_h * i), text, fill=(255, 255, 255), font=font)
    return np.asarray(image).copy()


class VideoWriter:
    """Frames in, an MP4 out. `add` takes RGB uint8 frames of one size; `close` finishes and renames the file."""

    def __init__(self, path: str | os.PathLike[str], fps: int = FPS) -> None:
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.stem}.tmp.mp4")
        self.fps = fps
        self.frames = 0
        self.size: tuple[int, int] | None = None
        self._gen: Any = None

    def add(self, frame: np.ndarray) -> None:
        arr = np.ascontiguousarray(frame, dtype=np.uint8)
        if arr.ndim != 3 or arr.shape[2] != 3:
            raise ValueError(f"a video frame must be H x W x 3, got shape {arr.shape}")
        h, w = arr.shape[:2]
        if self._gen is None:
            self._open(w, h)
        elif (w, h) != self.size:
            raise ValueError(f"frame size {w}x{h} differs from the video's {self.size[0]}x{self.size[1]}")
        self._gen.send(arr.tobytes())
        self.frames += 1

    def _open(self, w: int, h: int) -> None:
        import imageio_ffmpeg

        if w % 2 or h % 2:
            raise ValueError(f"H.264 yuv420p needs even frame sizes, got {w}x{h}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.size = (w, h)
        self._gen = imageio_ffmpeg.write_frames(
            str(self.tmp), (w, h), fps=self.fps, codec="libx264", pix_fmt_in="rgb24", pix_fmt_out="yuv420p",
            quality=None, bitrate=None, macro_block_size=1,
            output_params=["-crf", "23", "-preset", "veryfast", "-movflags", "+faststart"], ffmpeg_log_level="error",
        )
        self._gen.send(None)

    def close(self) -> Path | None:
        """Finish the file; returns its path, or None when no frame was added."""
        if self._gen is None:
            return None
        self._gen.close()
        self._gen = None
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        if self._gen is not None:
            try:
                self._gen.close()
            except Exception:  # noqa: BLE001 - the file is removed anyway
                pass
            self._gen = None
        if self.tmp.exists():
            self.tmp.unlink()


class EpisodeVideo:
    """The `on_frame` callback of one episode: annotates each frame and writes it.

    A failure to write never becomes the episode's failure: the first exception is kept in `error`, the video is
    dropped, and the episode goes on (its record is about the policy, not about the encoder).
    """

    def __init__(self, path: Path, arm: str, max_steps: int, interventions: Any = None) -> None:
        self.writer = VideoWriter(path)
        self.arm = arm
        self.max_steps = max_steps
        self.interventions = interventions  # a callable returning the guard's count so far, or None
        self.error: str | None = None

    def __call__(self, step: int, info: dict[str, Any]) -> None:
        if self.error is not None:
            return
        try:
            frame = info.get("frame")
            if frame is None:
                return
            lines = [f"step {step}/{self.max_steps}   {self.arm}"]
            if self.interventions is not None:
                lines.append(f"guard interventions: {self.interventions()}")
            self.writer.add(annotate(frame, lines))
        except Exception as exc:  # noqa: BLE001 - see the class docstring
            self.error = f"{type(exc).__name__}: {exc}"
            self.writer.abort()

    def close(self) -> Path | None:
        if self.error is not None:
            return None
        try:
            return self.writer.close()
        except Exception as exc:  # noqa: BLE001
            self.error = f"{type(exc).__name__}: {exc}"
            self.writer.abort()
            return None
