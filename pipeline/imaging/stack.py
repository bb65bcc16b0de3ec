"""Image stacks on disk: multi-page TIFF written and read one frame at a time.

Frames are 2-D unsigned integer arrays (8- or 16-bit), rows along y, columns along x.
Writing streams pages (zlib-compressed, deterministic bytes); reading yields pages one by one
so a multi-GB stack never has to fit in memory.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path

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
