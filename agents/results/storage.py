"""Files, written atomically: temp file in the same folder, fsync, rename, fsync folder.

A reader never sees half a file, and a crash leaves either the old file or the
new one. ``.npz`` archives are written with a fixed timestamp so that the same
arrays give the same bytes.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.law import Profiles

_EPOCH = (1980, 1, 1, 0, 0, 0)


def state_folder() -> Path:
    """dilic's folder in the user's state folder ($XDG_STATE_HOME, else ~/.local/state):
    agents' default checkpoints, and where the teams running on a host say where they listen."""
    return Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state") / "dilic"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()  # what open() would give; mkstemp makes 0600


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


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
    _fsync_dir(path.parent)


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


@dataclass
class Checkpoint:
    """An agent's learned profiles after trial ``iteration`` of run ``run``, and the
    profiles it started that trial from (``before``): a coordinator that resumes a
    run the trial of which it never recorded has it run again from those."""

    iteration: int
    run: str
    profiles: Profiles
    before: Profiles | None = None


def save_checkpoint(path: str | Path, cp: Checkpoint) -> None:
    arrays = {"iteration": np.array(cp.iteration), "run": np.array(cp.run), **cp.profiles.arrays(),
              "reach": np.array(cp.profiles.reach)}
    if cp.before is not None:
        arrays.update({f"before/{k}": v for k, v in cp.before.arrays().items()})
        arrays["before/reach"] = np.array(cp.before.reach)
    save_npz(path, arrays, compress=False)


def load_checkpoint(path: str | Path) -> Checkpoint | None:
    """The checkpoint at ``path``, or None when there is none."""
    try:
        with np.load(path) as z:
            def profiles(prefix: str) -> Profiles:
                arrays = {k: z[prefix + k].copy() for k in ("alpha", "theta", "sigma", "r")}
                # a checkpoint from before reach was kept: take every sample as reached
                reach = int(z[prefix + "reach"]) if prefix + "reach" in z.files else len(arrays["alpha"])
                return Profiles(**arrays, reach=reach)

            before = profiles("before/") if "before/alpha" in z.files else None
            return Checkpoint(iteration=int(z["iteration"]), run=str(z["run"]), profiles=profiles(""), before=before)
    except FileNotFoundError:
        return None


class Manifest:
    """An append-only journal of JSON lines, each fsynced before :meth:`append`
    returns: what it holds survives a crash (a torn last line is cut off when read)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def read(self) -> list[dict]:
        """Every complete record; a torn last line (a crash while writing it) is cut off."""
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return []
        records, good = [], 0
        for line in data.splitlines(keepends=True):
            try:
                if not line.endswith(b"\n"):
                    raise ValueError("no end of line")
                records.append(json.loads(line))
            except ValueError:
                if good + len(line) < len(data):  # not the last line: the file was edited
                    raise ValueError(f"{self.path}: line {len(records) + 1} is not a manifest record") from None
                with open(self.path, "r+b") as f:  # the last record was torn: drop it
                    f.truncate(good)
                    os.fsync(f.fileno())
                break
            good += len(line)
        return records

    def append(self, record: dict) -> None:
        line = json.dumps(record, separators=(",", ":"), allow_nan=True) + "\n"
        new = not self.path.exists()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "ab") as f:
            f.write(line.encode())
            f.flush()
            os.fsync(f.fileno())
        if new:  # the file's name is durable too
            _fsync_dir(self.path.parent)
