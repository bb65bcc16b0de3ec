"""Atomic, deterministic file output and content hashes.

Every file the pipeline writes goes through :class:`AtomicDir` or :func:`atomic_write`: the
bytes are written to a temporary name in the destination folder and renamed into place only
when complete, so an interrupted run never leaves a half-written output.  ``.npz`` archives are
written with fixed zip timestamps so that the same arrays give the same bytes.
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import hashlib
import io
import json
import os
import shutil
import tempfile
import zipfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import InputError

_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)  # fixed timestamp: same arrays, same bytes
TMP_PREFIX = ".tmp-"


def _umask() -> int:
    """The process's umask (read by setting and restoring it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def sha256_file(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's content, read in chunks (bounded memory)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def sha256_path(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of a file, or of a folder's files (names and contents, sorted, not
    recursive: a folder of frames)."""
    path = Path(path)
    if not path.is_dir():
        return sha256_file(path)
    h = hashlib.sha256()
    for p in sorted(q for q in path.iterdir() if q.is_file() and not q.name.startswith(".")):
        h.update(p.name.encode() + b"\0" + sha256_file(p).encode())
    return h.hexdigest()


def sha256_bytes(data: bytes) -> str:
    """Hex SHA-256 of a byte string."""
    return hashlib.sha256(data).hexdigest()


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace variation, for hashing settings."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_json_default)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, tuple | set | frozenset):
        return list(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def json_safe(obj: Any) -> Any:
    """``obj`` with every non-finite float (NaN, ±inf) replaced by ``None`` and NumPy values
    turned into Python ones, so that it is valid JSON (RFC 8259 has no NaN): ``null`` in a
    result file means "not estimated"."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | set | frozenset):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def dumps_json(obj: Any) -> str:
    """Human-readable JSON (indented, sorted keys) ending with a newline; non-finite numbers
    are written as ``null`` (:func:`json_safe`)."""
    return json.dumps(json_safe(obj), indent=2, sort_keys=True, default=_json_default,
                      allow_nan=False) + "\n"


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "wb") -> Iterator[Any]:
    """Open a temporary file beside ``path``; rename it onto ``path`` only on success.

    Parameters
    ----------
    path
        Final destination.  Its folder must exist.
    mode
        ``"wb"`` or ``"w"`` (text, UTF-8).
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX + path.name + ".", dir=path.parent)
    # mkstemp creates 0600; an output is an ordinary file (0644 under the usual umask)
    os.chmod(tmp, 0o666 & ~_umask())
    try:
        kwargs = {} if "b" in mode else {"encoding": "utf-8", "newline": "\n"}
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write text atomically."""
    with atomic_write(path, "w") as f:
        f.write(text)


def npz_bytes(arrays: Mapping[str, Any]) -> bytes:
    """Serialise arrays to ``.npz`` bytes, deterministically (fixed timestamps, sorted keys).

    Compressed with deflate.  Loadable with :func:`numpy.load`.
    """
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            arr = np.asanyarray(arrays[name])
            if arr.dtype == object:
                raise TypeError(f"array {name!r} has dtype object; store plain arrays only")
            info = zipfile.ZipInfo(name + ".npy", date_time=_ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            member = io.BytesIO()
            np.lib.format.write_array(member, arr, allow_pickle=False)
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def save_npz(path: str | os.PathLike[str], arrays: Mapping[str, Any]) -> None:
    """Write arrays to ``path`` as a deterministic, compressed ``.npz``, atomically."""
    data = npz_bytes(arrays)
    with atomic_write(path, "wb") as f:
        f.write(data)


def load_npz(path: str | os.PathLike[str], required: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Load a ``.npz`` into a dict, checking that ``required`` keys are present.

    Raises
    ------
    InputError
        If the file is missing, not an ``.npz`` archive, or lacks a required key.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        # numpy's text for a non-.npz file suggests allow_pickle: never the advice to give
        why = ("another kind of file" if "pickle" in str(exc)
               else str(exc) or type(exc).__name__)
        raise InputError(f"{path}: not a readable .npz archive ({why})") from None
    missing = [k for k in required if k not in out]
    if missing:
        raise InputError(f"{path}: missing array(s) {', '.join(missing)}")
    return out


def read_toml(path: str | os.PathLike[str], what: str = "file") -> dict[str, Any]:
    """A TOML file as a dict; InputError for a missing file or invalid TOML (naming it)."""
    import tomllib

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: {what} not found")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None


class AtomicDir:
    """Collect a stage's output files in a hidden temporary folder; publish them all at once.

    Use as a context manager.  Files are written under :attr:`tmp`; on a clean exit every
    file is renamed into ``dest`` (each rename is atomic, and all happen only after every file
    is complete).  On an exception nothing is published and the temporary folder is removed.

    Parameters
    ----------
    dest
        Destination folder, created if needed.
    """

    def __init__(self, dest: str | os.PathLike[str]) -> None:
        self.dest = Path(dest)
        self.tmp: Path | None = None

    def __enter__(self) -> AtomicDir:
        try:
            self.dest.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"{self.dest}: cannot create output folder ({exc.strerror})") from None
        self.tmp = Path(tempfile.mkdtemp(prefix=TMP_PREFIX, dir=self.dest))
        return self

    def path(self, name: str) -> Path:
        """Where to write the output file ``name`` (inside the temporary folder)."""
        assert self.tmp is not None, "AtomicDir used outside its context"
        return self.tmp / name

    def __exit__(self, exc_type, exc, tb) -> None:
        assert self.tmp is not None
        try:
            if exc_type is None:
                for f in sorted(self.tmp.iterdir()):
                    with open(f, "rb") as fh:
                        os.fsync(fh.fileno())
                    os.replace(f, self.dest / f.name)
        finally:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None


LOCK_NAME = ".lock"


class FolderLock:
    """Hold a folder for one writer: a second one gets an InputError naming the holder.

    An advisory ``flock`` on ``FOLDER/.lock``: the kernel drops it when its holder exits,
    however it exits, so a lock left by a killed run is taken over without any clean-up.
    The file records the holder (pid, host, start time) for the message.

    Parameters
    ----------
    folder
        The folder to hold; created if needed.
    what
        What holds it, for the message (``"run"``, ``"sweep"``).
    """

    def __init__(self, folder: str | os.PathLike[str], what: str = "run") -> None:
        self.folder = Path(folder)
        self.what = what
        self._fd: int | None = None

    def __enter__(self) -> FolderLock:
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.folder / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o666 & ~_umask())
        except OSError as exc:
            raise InputError(f"{self.folder}: cannot create or lock the folder "
                             f"({exc.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 4096).decode("utf-8", "replace").strip() or "another process"
            os.close(fd)
            raise InputError(f"{self.folder}: in use by another {self.what} ({holder}); wait "
                             "for it to finish or choose another --out") from None
        os.ftruncate(fd, 0)
        now = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
        os.write(fd, f"pid {os.getpid()} on {os.uname().nodename} since {now}\n".encode())
        self._fd = fd
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._fd is not None:
            os.ftruncate(self._fd, 0)
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


def remove_stale_temporaries(folder: str | os.PathLike[str]) -> None:
    """Delete temporary files or folders left by a run that was killed mid-write."""
    folder = Path(folder)
    if not folder.is_dir():
        return
    for p in folder.glob(TMP_PREFIX + "*"):
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
