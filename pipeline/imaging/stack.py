"""Image stacks on disk, read and written one frame at a time.

Three kinds of stack are read: multi-page TIFF (8/16-bit), video files that OpenCV decodes,
and folders of single images (sorted naturally: img2 before img10).  :func:`open_stack` picks
the reader from the path; every reader yields 2-D frames one by one, so a multi-GB stack never
has to fit in memory, and checks that every frame has the first frame's shape and dtype,
naming the file and the frame when one does not.

Frames are 2-D unsigned integer arrays, rows along y, columns along x.  Writing streams TIFF
pages (zlib-compressed, deterministic bytes).
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import tifffile
from numpy.typing import NDArray

from pipeline.errors import InputError


def write_tiff_stack(path: str | os.PathLike[str], frames: Iterable[NDArray]) -> int:
    """Write frames as a multi-page TIFF, one page at a time.

    Parameters
    ----------
    path
        Output file (written in place: wrap in an atomic folder for atomicity).
    frames
        2-D uint8 or uint16 arrays of one shape.

    Returns
    -------
    int
        Number of pages written.
    """
    n = 0
    shape = dtype = None
    with tifffile.TiffWriter(path) as tif:
        for frame in frames:
            frame = np.asarray(frame)
            if frame.ndim != 2 or frame.dtype not in (np.uint8, np.uint16):
                raise ValueError(f"frame {n}: expected a 2-D uint8/uint16 array, "
                                 f"got {frame.dtype} {frame.shape}")
            if shape is None:
                shape, dtype = frame.shape, frame.dtype
            elif frame.shape != shape or frame.dtype != dtype:
                raise ValueError(f"frame {n}: {frame.dtype} {frame.shape} differs from frame 0 "
                                 f"({dtype} {shape})")
            tif.write(frame, compression="zlib", contiguous=False, metadata=None)
            n += 1
    return n


def iter_tiff_stack(path: str | os.PathLike[str]) -> Iterator[NDArray]:
    """Yield the pages of a TIFF stack one at a time.

    Raises
    ------
    InputError
        Missing or unreadable file, a corrupt page, or a page whose shape or dtype differs
        from the first; the message names the file and the frame.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: image stack not found")
    try:
        tif = tifffile.TiffFile(path)
    except Exception as exc:  # tifffile raises several types for a bad header
        raise InputError(f"{path}: not a readable TIFF ({exc})") from None
    with tif:
        first = None
        for i, page in enumerate(tif.pages):
            try:
                frame = page.asarray()
            except Exception as exc:
                raise InputError(f"{path}: frame {i} is unreadable ({exc})") from None
            if frame.ndim != 2:
                raise InputError(f"{path}: frame {i} has shape {frame.shape}; expected a "
                                 "single-channel 2-D image")
            if first is None:
                first = (frame.shape, frame.dtype)
            elif (frame.shape, frame.dtype) != first:
                raise InputError(f"{path}: frame {i} is {frame.dtype} {frame.shape}, frame 0 is "
                                 f"{first[1]} {first[0]}")
            yield frame
        if first is None:
            raise InputError(f"{path}: the stack has no frames")


IMAGE_SUFFIXES = (".tif", ".tiff", ".png", ".bmp", ".jpg", ".jpeg", ".pgm")
VIDEO_SUFFIXES = (".avi", ".mp4", ".mov", ".mkv", ".mj2", ".mpg", ".mpeg", ".wmv")
# FourCCs of lossless video codecs (FFV1, HuffYUV, Lagarith, PNG, raw grey/RGB)
LOSSLESS_FOURCC = frozenset({"FFV1", "HFYU", "FFVH", "LAGS", "MPNG", "PNG", "Y800", "GREY",
                             "Y8", "RGBA", "RAW", "DIB", ""})


def natural_key(name: str) -> list:
    """Sort key that orders embedded numbers numerically (frame2 < frame10)."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def _to_gray(frame: NDArray, where: str) -> NDArray:
    if frame.ndim == 3 and frame.shape[2] in (3, 4):
        # a colour camera or an encoder's RGB output: the dots are grey, take luminance
        code = cv2.COLOR_BGRA2GRAY if frame.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        return cv2.cvtColor(frame, code)
    if frame.ndim != 2:
        raise InputError(f"{where}: shape {frame.shape}; expected a 2-D grey image")
    return frame


@dataclass(frozen=True)
class Stack:
    """A readable image stack: iterate it for frames (2-D arrays), one at a time.

    Attributes
    ----------
    path
        The TIFF file, video file or folder.
    kind
        ``"tiff"``, ``"video"`` or ``"folder"``.
    n_frames
        Number of frames (for a video, as the container reports it; checked while reading).
    """

    path: Path
    kind: str
    n_frames: int
    files: tuple[Path, ...] = ()
    codec: str = ""  # a video's FourCC

    @property
    def lossy(self) -> bool:
        """Whether the frames went through a lossy codec (JPEG files, a non-lossless video)."""
        if self.kind == "video":
            return self.codec.strip().upper() not in LOSSLESS_FOURCC
        if self.kind == "folder":
            return any(f.suffix.lower() in (".jpg", ".jpeg") for f in self.files)
        return False

    def lossy_warning(self) -> str | None:
        """A warning for a lossy stack, with what it did to a shipped sample; else None."""
        if not self.lossy:
            return None
        what = (f"codec {self.codec.strip() or '?'}" if self.kind == "video"
                else "JPEG compression")
        return (f"{self.path}: {what} is lossy: block artefacts bias sub-pixel positions and "
                "pass for dots (smooth_uniform's 2 px dots through OpenCV's MJPG: 353 "
                "detections a frame for 163 markers, the markers rejected as contrast "
                "outliers); record losslessly (TIFF, PNG, FFV1)")

    def __iter__(self) -> Iterator[NDArray]:
        if self.kind == "tiff":
            yield from iter_tiff_stack(self.path)
        elif self.kind == "folder":
            yield from _iter_folder(self.files, self.path)
        else:
            yield from _iter_video(self.path)

    def first(self) -> NDArray:
        """The first frame."""
        return next(iter(self))

    def __len__(self) -> int:
        return self.n_frames

    def __getitem__(self, index: int) -> NDArray:
        """Frame ``index`` (negative from the end), read on its own: a TIFF page or a
        folder's file directly; a video by reading up to it (codecs seek unreliably)."""
        if isinstance(index, bool) or not isinstance(index, int | np.integer):
            raise TypeError(f"a stack is indexed by one frame number, not {index!r} (iterate "
                            "it, or take frames one by one)")
        i = int(index) + (self.n_frames if index < 0 else 0)
        if not 0 <= i < self.n_frames:
            raise IndexError(f"{self.path}: frame {index} is out of range (the stack has "
                             f"{self.n_frames} frames)")
        if self.kind == "tiff":
            try:
                with tifffile.TiffFile(self.path) as tif:
                    frame = tif.pages[i].asarray()
            except Exception as exc:
                raise InputError(f"{self.path}: frame {i} is unreadable ({exc})") from None
            if frame.ndim != 2:
                raise InputError(f"{self.path}: frame {i} has shape {frame.shape}; expected "
                                 "a single-channel 2-D image")
            return frame
        if self.kind == "folder":
            return next(_iter_folder(self.files[i:i + 1], self.path))
        for k, frame in enumerate(self):
            if k == i:
                return frame
        raise InputError(f"{self.path}: the video ends before frame {i}")


def open_stack(path: str | os.PathLike[str]) -> Stack:
    """Open a TIFF stack, a video file or a folder of images for frame-by-frame reading.

    Raises
    ------
    InputError
        Missing path, unknown file type, an empty folder, or an unreadable file.
    """
    path = Path(path)
    if path.is_dir():
        files = tuple(sorted((p for p in path.iterdir()
                              if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
                             key=lambda p: natural_key(p.name)))
        if not files:
            raise InputError(f"{path}: folder holds no images ({', '.join(IMAGE_SUFFIXES)})")
        return Stack(path=path, kind="folder", n_frames=len(files), files=files)
    if not path.is_file():
        raise InputError(f"{path}: image stack not found")
    suffix = path.suffix.lower()
    if suffix in (".tif", ".tiff"):
        try:
            with tifffile.TiffFile(path) as tif:
                n = len(tif.pages)
        except Exception as exc:
            raise InputError(f"{path}: not a readable TIFF ({exc})") from None
        if n == 0:
            raise InputError(f"{path}: the stack has no frames")
        return Stack(path=path, kind="tiff", n_frames=n)
    if suffix in VIDEO_SUFFIXES:
        cap = cv2.VideoCapture(str(path))
        try:
            if not cap.isOpened():
                raise InputError(f"{path}: OpenCV cannot open this video")
            n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little")
        finally:
            cap.release()
        return Stack(path=path, kind="video", n_frames=max(n, 0),
                     codec=fourcc.decode("ascii", "replace"))
    raise InputError(f"{path}: unknown stack type {suffix!r}; expected a TIFF, a video "
                     f"({', '.join(VIDEO_SUFFIXES)}) or a folder of images")


def _check(frame: NDArray, first: tuple | None, where: str) -> tuple:
    sig = (frame.shape, frame.dtype)
    if first is not None and sig != first:
        raise InputError(f"{where} is {frame.dtype} {frame.shape}, frame 0 is "
                         f"{first[1]} {first[0]}")
    return sig


def _iter_folder(files: tuple[Path, ...], folder: Path) -> Iterator[NDArray]:
    first = None
    for i, f in enumerate(files):
        frame = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        where = f"{f}: frame {i}"
        if frame is None:
            raise InputError(f"{where} is unreadable (corrupt or not an image)")
        frame = _to_gray(frame, where)
        first = _check(frame, first, where)
        yield frame


def _iter_video(path: Path) -> Iterator[NDArray]:
    cap = cv2.VideoCapture(str(path))
    try:
        first = None
        i = 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            frame = _to_gray(frame, f"{path}: frame {i}")
            first = _check(frame, first, f"{path}: frame {i}")
            yield frame
            i += 1
        if i == 0:
            raise InputError(f"{path}: the video has no readable frame")
    finally:
        cap.release()


def check_frame_shape(scene, frame: NDArray, path: Path) -> None:
    """Refuse frames whose size is not the scene's ``[camera]`` (InputError naming both)."""
    want = (scene.camera.height_px, scene.camera.width_px)
    if frame.shape != want:
        raise InputError(f"{path}: frames are {frame.shape[0]} × {frame.shape[1]} px, the "
                         f"scene's [camera] says {want[0]} × {want[1]} (height × width)")
