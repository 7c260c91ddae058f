"""Write an episode's rgb frames as an animated GIF (Pillow) or an H.264 MP4 (PyAV's bundled FFmpeg)."""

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
        return _write_mp4(frames, path, fps)
    raise UserError(f"{path}: video must end in .gif or .mp4")


def _write_mp4(frames: list[np.ndarray], path: Path, fps: int) -> Path:
    try:
        import av
    except ImportError:
        raise UserError(f"{path}: MP4 needs PyAV: pip install 'ipcc-sim[video]' (or write a .gif)") from None
    h, w = frames[0].shape[:2]
    H, W = h + h % 2, w + w % 2  # yuv420p needs even sides
    tmp = path.with_name(f".{path.name}.tmp")
    with av.open(str(tmp), mode="w", format="mp4") as container:
        stream = container.add_stream("libx264" if "libx264" in av.codecs_available else "mpeg4", rate=fps)
        stream.width, stream.height, stream.pix_fmt = W, H, "yuv420p"
        for f in frames:
            padded = np.zeros((H, W, 3), dtype=np.uint8)
            padded[:h, :w] = f[..., :3]
            for packet in stream.encode(av.VideoFrame.from_ndarray(padded, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    tmp.replace(path)  # atomic: a failed encode leaves no half-written video
    return path
