"""Files, written atomically: temp file in the same folder, fsync, rename, fsync folder.

A reader never sees half a file, and a crash leaves either the old file or the
new one. ``.npz`` archives are written with a fixed timestamp so that the same
arrays give the same bytes.
"""

from __future__ import annotations

import io
import os
import tempfile
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .law import Profiles

_EPOCH = (1980, 1, 1, 0, 0, 0)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()  # what open() would give; mkstemp makes 0600


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, _FILE_MODE)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def npz_bytes(arrays: Mapping[str, np.ndarray], compress: bool = True) -> bytes:
    """An ``.npz`` archive (readable by ``np.load``) with fixed timestamps."""
    buf = io.BytesIO()
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, "w", compression=method) as z:
        for name, arr in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
            info.compress_type = method
            z.writestr(info, member.getvalue())
    return buf.getvalue()


def save_npz(path: str | Path, arrays: Mapping[str, np.ndarray], compress: bool = True) -> None:
    atomic_write_bytes(path, npz_bytes(arrays, compress))


def save_checkpoint(path: str | Path, iteration: int, profiles: Profiles, run: str = "") -> None:
    """An agent's learned profiles after trial ``iteration`` of run ``run``."""
    save_npz(path, {"iteration": np.array(iteration), "run": np.array(run), **profiles.arrays()}, compress=False)


def load_checkpoint(path: str | Path) -> tuple[int, str, Profiles] | None:
    """(iteration, run, profiles) from a checkpoint, or None when there is none."""
    try:
        with np.load(path) as z:
            return int(z["iteration"]), str(z["run"]), Profiles(
                alpha=z["alpha"].copy(), theta=z["theta"].copy(), sigma=z["sigma"].copy(), r=z["r"].copy()
            )
    except FileNotFoundError:
        return None
