"""Write an episode's rgb frames as an animated GIF (Pillow) or MP4 (matplotlib + ffmpeg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ipcc_sim.errors import UserError


def write_video(frames: list[np.ndarray], path: str | Path, fps: int = 10) -> Path:
    """Write ``frames`` (each (H, W, 3) uint8) to ``path``; the suffix picks .gif or .mp4."""
    path = Path(path)
    if not frames:
        raise UserError("no frames to write")
    suffix = path.suffix.lower()
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
        return path
    if suffix == ".mp4":
        import shutil

        if shutil.which("ffmpeg") is None:
            raise UserError(f"{path}: MP4 needs ffmpeg on PATH; write a .gif instead")
        from matplotlib.animation import FFMpegWriter
        from matplotlib.figure import Figure

        h, w = frames[0].shape[:2]
        fig = Figure(figsize=(w / 100, h / 100), dpi=100)
        ax = fig.add_axes((0, 0, 1, 1))
        ax.axis("off")
        im = ax.imshow(frames[0])
        writer = FFMpegWriter(fps=fps)
        with writer.saving(fig, str(path), dpi=100):
            for f in frames:
                im.set_data(f)
                writer.grab_frame()
        return path
    raise UserError(f"{path}: video must end in .gif or .mp4")
