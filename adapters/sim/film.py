"""Frames of a running world, saved as an animated GIF (Pillow).

A :class:`Film` collects pictures (:mod:`sensorimotor.adapters.sim.draw`) as a world runs and writes
them as one looping GIF, under a temporary name renamed when complete, so a stopped run never leaves
half a file. Frames are reduced to one shared palette of the drawing's flat colours, which keeps a
GIF of a few hundred frames well under a megabyte or two.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from PIL import Image

__all__ = ["MAX_FRAMES", "Film"]

MAX_FRAMES = 3000
"""The most frames one film holds (about 100 MB of pictures at the default size)."""


class Film:
    """Pictures in order, written as an animated GIF at ``fps`` frames per second."""

    def __init__(self, fps: float = 10.0, max_frames: int = MAX_FRAMES) -> None:
        if not 0 < fps <= 50:
            raise ValueError(f"fps {fps}; allowed: a number in (0, 50]")
        if max_frames < 1:
            raise ValueError(f"max_frames {max_frames}; allowed: an integer >= 1")
        self.fps = fps
        self.max_frames = max_frames
        self.frames: list[Image.Image] = []

    def add(self, image: Image.Image) -> None:
        """Append a picture; ValueError past ``max_frames``."""
        if len(self.frames) >= self.max_frames:
            raise ValueError(
                f"more than {self.max_frames} frames; film fewer steps (--every, --window)"
            )
        self.frames.append(image.convert("RGB"))

    def __len__(self) -> int:
        return len(self.frames)

    def save(self, path: str | Path) -> Path:
        """Write the GIF to ``path`` (atomically); the path written."""
        if not self.frames:
            raise ValueError("no frames to save: the filmed steps were never reached")
        target = Path(path)
        folder = target.parent if str(target.parent) else Path(".")
        if not folder.is_dir():
            raise ValueError(f"{target}: folder {folder} does not exist")
        palette = _palette(self.frames)
        frames = [f.quantize(palette=palette, dither=Image.Dither.NONE) for f in self.frames]
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".gif", dir=folder)
        os.close(fd)
        try:
            frames[0].save(
                tmp,
                format="GIF",
                save_all=True,
                append_images=frames[1:],
                duration=round(1000 / self.fps),
                loop=0,
                optimize=False,
            )
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # as an ordinary new file, not mkstemp's 0600
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return target


def _palette(frames: list[Image.Image]) -> Image.Image:
    """One palette for all frames, from up to 16 of them side by side (so that a colour
    seen only now and then, a penalty's red, is in it)."""
    sample = frames[:: max(1, len(frames) // 16)][:16]
    width, height = sample[0].size
    sheet = Image.new("RGB", (width * len(sample), height))
    for i, frame in enumerate(sample):
        sheet.paste(frame, (i * width, 0))
    return sheet.quantize(colors=96, method=Image.Quantize.MEDIANCUT)
