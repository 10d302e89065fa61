"""MP4 writing (H.264, browser-playable), contact sheets and side-by-side frames."""

from __future__ import annotations

import av
import numpy as np
import pytest
from PIL import Image

from pipelines.video import (LABEL_HEIGHT, contact_sheet, read_video, sheet_indices, side_by_side,
                             write_mp4)


def moving_square(t: int, h: int, w: int) -> np.ndarray:
    """A white square sliding over a grey gradient: smooth content that encodes well."""
    frames = np.empty((t, h, w, 3), np.uint8)
    frames[:] = np.linspace(40, 200, w, dtype=np.uint8)[None, None, :, None]
    for k in range(t):
        x = (3 * k) % (w - 8)
        frames[k, 4:12, x:x + 8] = 255
    return frames


def test_mp4_is_h264_and_decodes_back(tmp_path):
    frames = moving_square(12, 48, 64)
    path = write_mp4(tmp_path / "clip.mp4", frames, fps=5)
    with av.open(str(path)) as src:
        stream = src.streams.video[0]
        assert stream.codec_context.name == "h264"
        assert stream.codec_context.pix_fmt == "yuv420p"
        assert float(stream.average_rate) == pytest.approx(5.0)
    decoded, fps = read_video(path)
    assert decoded.shape == frames.shape
    assert fps == pytest.approx(5.0)
    # lossy but close (crf 18); the moving square is where it is
    assert np.abs(decoded.astype(int) - frames.astype(int)).mean() < 4.0
    assert decoded[7, 8, 3 * 7 + 4].min() > 200


def test_mp4_faststart_puts_index_first(tmp_path):
    raw = write_mp4(tmp_path / "a.mp4", moving_square(6, 32, 32), fps=10).read_bytes()
    assert 0 <= raw.find(b"moov") < raw.find(b"mdat")


def test_mp4_pads_odd_sizes(tmp_path):
    decoded, _ = read_video(write_mp4(tmp_path / "odd.mp4", moving_square(5, 33, 45), fps=5))
    assert decoded.shape == (5, 34, 46, 3)


def test_mp4_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="uint8"):
        write_mp4(tmp_path / "x.mp4", np.zeros((3, 16, 16, 3), np.float32), fps=5)
    with pytest.raises(ValueError, match="fps"):
        write_mp4(tmp_path / "x.mp4", np.zeros((3, 16, 16, 3), np.uint8), fps=0)


def test_sheet_indices_evenly_spaced():
    assert sheet_indices(50, 8).tolist() == [0, 7, 14, 21, 28, 35, 42, 49]
    assert sheet_indices(3, 8).tolist() == [0, 1, 2]


def test_contact_sheet_size_and_content(tmp_path):
    frames = moving_square(40, 32, 64)  # tiles: upscaled x2 to 128 px wide
    path = contact_sheet(tmp_path / "sheet.png", frames, n=8, cols=4)
    with Image.open(path) as im:
        img = np.asarray(im)
    assert img.shape == (2 * (64 + LABEL_HEIGHT), 4 * 128, 3)
    # the first tile is frame 0, upscaled with nearest neighbour
    np.testing.assert_array_equal(img[:64:2, :128:2], frames[0])
    # the label strip has dark text on white
    strip = img[64:64 + LABEL_HEIGHT, :128]
    assert strip.min() < 100 and np.median(strip) == 255


def test_contact_sheet_labels(tmp_path):
    frames = moving_square(4, 128, 128)
    path = contact_sheet(tmp_path / "s.png", frames, n=4, cols=2, labels=["a", "b", "c", "d"])
    with Image.open(path) as im:
        assert im.size == (2 * 128, 2 * (128 + LABEL_HEIGHT))
    with pytest.raises(ValueError, match="labels"):
        contact_sheet(tmp_path / "s.png", frames, n=2, labels=["a", "b", "c"])


def test_side_by_side_pads_shorter_video():
    a = moving_square(5, 16, 24)
    b = moving_square(3, 16, 16)
    out = side_by_side(a, b)
    assert out.shape == (5, 16, 40, 3)
    np.testing.assert_array_equal(out[:, :, :24], a)
    np.testing.assert_array_equal(out[4, :, 24:], b[-1])
    tall = side_by_side(a, moving_square(5, 20, 16))
    assert tall.shape == (5, 20, 40, 3) and tall[:, 16:, :24].max() == 0
