"""Videos and contact sheets of recorded frames, for people to look at.

Frames are `(T, H, W, 3)` uint8 RGB arrays, row 0 at the top (as the renderer returns them).
MP4s are H.264 (`libx264`, yuv420p, `+faststart`) so they play in a browser; OpenCV's wheels cannot
write H.264, PyAV's can.
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import numpy as np

LABEL_HEIGHT = 14  # px of the label strip under each contact-sheet tile
MIN_TILE = 128     # contact-sheet tiles are upscaled (integer factor) to at least this width, px


def _check_frames(frames: np.ndarray, name: str = "frames") -> np.ndarray:
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"{name} must be (T, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
    if len(frames) == 0:
        raise ValueError(f"{name} is empty")
    return frames


def _pad_even(frames: np.ndarray) -> np.ndarray:
    """Repeat the last row / column so height and width are even (yuv420p needs it)."""
    _, h, w, _ = frames.shape
    if h % 2 == 0 and w % 2 == 0:
        return frames
    return np.pad(frames, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), mode="edge")


def write_mp4(path: str | os.PathLike, frames: np.ndarray, fps: float, crf: int = 18) -> Path:
    """Write `frames` (T, H, W, 3) uint8 as an H.264 MP4 at `fps` frames per second.

    Odd sizes are padded to even by repeating the last row/column. `crf` is x264's constant rate
    factor (0 lossless .. 51 worst; 18 is visually lossless). Returns the path.
    """
    import av

    frames = _pad_even(_check_frames(frames))
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _, h, w, _ = frames.shape
    with av.open(str(path), mode="w", format="mp4", container_options={"movflags": "+faststart"}) as out:
        stream = out.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        stream.options = {"crf": str(int(crf)), "preset": "veryfast"}
        for f in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(f), format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path


def read_video(path: str | os.PathLike) -> tuple[np.ndarray, float]:
    """Decode a video file to `(frames (T, H, W, 3) uint8, fps)`."""
    import av

    with av.open(str(path)) as src:
        stream = src.streams.video[0]
        fps = float(stream.average_rate or stream.guessed_rate or 0)
        frames = [f.to_ndarray(format="rgb24") for f in src.decode(stream)]
    if not frames:
        raise ValueError(f"{path} has no video frames")
    return np.stack(frames), fps


def sheet_indices(n_frames: int, n: int) -> np.ndarray:
    """`min(n, n_frames)` evenly spaced frame indices from 0 to n_frames - 1 (both included)."""
    k = max(1, min(int(n), int(n_frames)))
    return np.unique(np.round(np.linspace(0, n_frames - 1, k)).astype(int))


def contact_sheet(path: str | os.PathLike, frames: np.ndarray, n: int = 8, cols: int = 4,
                  labels: list[str] | None = None) -> Path:
    """Save a PNG grid of `n` evenly spaced frames (see `sheet_indices`), each labelled.

    Tiles are the frames upscaled by the smallest integer factor `s` that makes them at least
    `MIN_TILE` px wide, with a `LABEL_HEIGHT` px strip underneath: the sheet is
    `cols * W * s` wide and `rows * (H * s + LABEL_HEIGHT)` high, `rows = ceil(tiles / cols)`.
    `labels` is one string per frame of `frames` or one per tile; by default the frame index
    (``"t=12"``). Returns the path.
    """
    from PIL import Image, ImageDraw

    frames = _check_frames(frames)
    idx = sheet_indices(len(frames), n)
    if labels is None:
        texts = [f"t={i}" for i in idx]
    elif len(labels) == len(frames):
        texts = [str(labels[i]) for i in idx]
    elif len(labels) == len(idx):
        texts = [str(s) for s in labels]
    else:
        raise ValueError(f"labels must have one entry per frame ({len(frames)}) or per tile ({len(idx)}), "
                         f"got {len(labels)}")
    cols = max(1, min(int(cols), len(idx)))
    rows = -(-len(idx) // cols)
    _, h, w, _ = frames.shape
    s = max(1, -(-MIN_TILE // w))
    tw, th = w * s, h * s + LABEL_HEIGHT
    sheet = Image.new("RGB", (cols * tw, rows * th), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for k, (i, text) in enumerate(zip(idx, texts)):
        x, y = (k % cols) * tw, (k // cols) * th
        tile = Image.fromarray(frames[i])
        if s > 1:
            tile = tile.resize((tw, h * s), Image.NEAREST)
        sheet.paste(tile, (x, y))
        draw.text((x + 2, y + h * s + 1), text, fill=(0, 0, 0))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(path, format="PNG")
    return path


def side_by_side(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Frames of `a` and `b` next to each other (`a` left), shape (T, max H, Wa + Wb, 3).

    The shorter video is padded to the longer one's length by repeating its last frame; a shorter
    frame height is padded with black at the bottom.
    """
    a, b = _check_frames(a, "a"), _check_frames(b, "b")
    t, h = max(len(a), len(b)), max(a.shape[1], b.shape[1])

    def fit(v: np.ndarray) -> np.ndarray:
        if len(v) < t:
            v = np.concatenate([v, np.repeat(v[-1:], t - len(v), axis=0)])
        if v.shape[1] < h:
            v = np.pad(v, ((0, 0), (0, h - v.shape[1]), (0, 0), (0, 0)))
        return v

    return np.concatenate([fit(a), fit(b)], axis=2)


__all__ = ["write_mp4", "read_video", "contact_sheet", "side_by_side", "sheet_indices"]


def episode_video(out_dir: str | os.PathLike, episode: int, *, store: str | None = None, pairs: str | None = None,
                  key: str = "rgb") -> dict:
    """An mp4 and a PNG contact sheet in `out_dir` of one episode of `store`, or of one pair of `pairs`
    (source | target, frame-matched): {"mp4", "png", "frames"}."""
    from pipelines.pairs import open_pairs
    from pipelines.store import EpisodeStore

    if (store is None) == (pairs is None):
        raise ValueError("give either a store or --pairs PAIRS")
    if pairs is not None:
        p = open_pairs(pairs)
        frames, fps, name = side_by_side(*p.frames(episode, key)), float(p.store.attrs.get("fps", 5)), Path(pairs).stem
    else:
        s = EpisodeStore.open(store, mode="r")
        if not 0 <= episode < s.n_episodes:
            raise ValueError(f"episode must be in 0..{s.n_episodes - 1}, got {episode}")
        if key not in s.keys:
            raise ValueError(f"no image key {key!r}; keys: {', '.join(s.keys)}")
        sl = s.episode_slice(episode)
        frames, fps, name = s.frames(key, sl.start, sl.stop), float(s.attrs.get("fps", 5)), Path(store).stem
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    stem = Path(out_dir) / f"{name}_{'pair' if pairs is not None else 'ep'}{episode:04d}"
    return {"mp4": str(write_mp4(f"{stem}.mp4", frames, fps=fps)), "png": str(contact_sheet(f"{stem}.png", frames)),
            "frames": len(frames)}
