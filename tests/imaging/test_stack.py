"""Stack readers: TIFF, video, folders; clear errors for bad stacks."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import tifffile

from pipeline.errors import InputError
from pipeline.imaging.stack import natural_key, open_stack, write_tiff_stack


def test_folder_natural_sort_and_mismatch(tmp_path):
    for k in (1, 2, 10):
        cv2.imwrite(str(tmp_path / f"frame{k}.png"), np.full((6, 7), k, np.uint16))
    st = open_stack(tmp_path)
    assert st.kind == "folder" and st.n_frames == 3
    assert [int(f[0, 0]) for f in st] == [1, 2, 10]
    cv2.imwrite(str(tmp_path / "frame11.png"), np.zeros((5, 7), np.uint16))
    with pytest.raises(InputError, match=r"frame11.png: frame 3 is uint16 \(5, 7\)"):
        list(open_stack(tmp_path))
    assert natural_key("a2") < natural_key("a10")


def test_empty_folder_and_unknown_type(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="holds no images"):
        open_stack(tmp_path / "empty")
    (tmp_path / "x.dat").write_bytes(b"\0")
    with pytest.raises(InputError, match="unknown stack type"):
        open_stack(tmp_path / "x.dat")
    with pytest.raises(InputError, match="not found"):
        open_stack(tmp_path / "missing.tif")


def test_video_round_trip(tmp_path):
    path = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48), True)
    for k in range(4):
        w.write(np.full((48, 64, 3), 40 * k + 20, np.uint8))
    w.release()
    st = open_stack(path)
    frames = list(st)
    assert st.kind == "video" and len(frames) == 4 and frames[0].shape == (48, 64)
    assert abs(int(frames[2].mean()) - 100) <= 3


def test_truncated_tiff_names_the_frame(tmp_path):
    p = tmp_path / "s.tif"
    rng = np.random.default_rng(0)
    write_tiff_stack(p, [rng.integers(0, 255, (64, 64), dtype=np.uint8) for _ in range(4)])
    data = p.read_bytes()
    cut = tmp_path / "cut.tif"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(InputError, match="cut.tif"):
        list(open_stack(cut))
    bad = tmp_path / "bad.tif"
    with tifffile.TiffWriter(bad) as tw:
        tw.write(np.zeros((4, 4), np.uint8))
        tw.write(np.zeros((4, 4), np.uint16))
    with pytest.raises(InputError, match="frame 1 is uint16"):
        list(open_stack(bad))


def test_tiff_round_trip_keeps_dtype_and_order(tmp_path):
    frames = [np.full((8, 9), i, np.uint16) for i in range(3)]
    p = tmp_path / "s.tif"
    assert write_tiff_stack(p, frames) == 3
    back = list(open_stack(p))
    assert [f[0, 0] for f in back] == [0, 1, 2] and back[0].dtype == np.uint16
    with pytest.raises(ValueError, match="frame 1"):
        write_tiff_stack(tmp_path / "m.tif", [frames[0], np.zeros((4, 4), np.uint16)])
    bad = tmp_path / "bad.tif"
    bad.write_bytes(b"not a tiff at all")
    with pytest.raises(InputError, match="bad.tif: not a readable TIFF"):
        open_stack(bad)


def test_a_stack_has_a_length_and_random_access_like_a_sequence(tmp_path):
    """``len(stack)``, ``stack[i]`` and ``stack[-1]`` for a TIFF, a folder and a video, the
    same frames iteration gives; out-of-range and non-integer indices are clear errors."""
    frames = [np.full((6, 7), 30 * k + 5, np.uint8) for k in range(4)]
    write_tiff_stack(tmp_path / "s.tif", frames)
    (tmp_path / "f").mkdir()
    for k, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / "f" / f"frame{k}.png"), f)
    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48), True)
    for k in range(4):
        w.write(np.full((48, 64, 3), 40 * k + 20, np.uint8))
    w.release()
    for path in (tmp_path / "s.tif", tmp_path / "f", video):
        st = open_stack(path)
        assert len(st) == 4
        every = list(st)
        for i in (0, 2, -1):
            np.testing.assert_array_equal(st[i], every[i])
        with pytest.raises(IndexError, match="out of range"):
            st[4]
        with pytest.raises(TypeError, match="one frame number"):
            st[1:3]
