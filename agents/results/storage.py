"""Files, written atomically: temp file in the same folder, fsync, rename, fsync folder.

A reader never sees half a file, and a crash leaves either the old file or the
new one. ``.npz`` archives and trial files are written with a fixed timestamp so
that the same arrays give the same bytes.

A trial file (:func:`trial_bytes`, :func:`read_trial`) is a zip archive, stored
uncompressed, of ``index.json`` and one member per array. ``index.json`` gives
each array's name, dtype, shape and codec. A member is one zstd frame of:

- ``zstd``: the array's bytes, little-endian, C order (integers, scalars);
- ``delta2+shuffle+zstd``: a float array, as the same-width integers its bits
  are, differenced twice along the first axis (y[0] = x[0], y[n] = x[n] - x[n-1],
  twice, wrapping), taken column by column (Fortran order: each joint's series
  in one run), its bytes then grouped by significance (all first bytes, then all
  second bytes, ...). Exact for the dtype stored: decoding sums twice.

A float array's entry also holds ``sha256``, the digest of its numbers as
computed (float64, little-endian, C order). Two trial files are then equal byte
for byte exactly when their float64 numbers are, float32 storage or not: the
byte-for-byte checks across engines and transports lose nothing.

A smooth series differenced twice is mostly small integers, and zstd packs those
tightly: a trial of the paper's experiment takes 0.37 MB as float32 where the
float64 ``.npz`` took 3.0 MB, in 16 ms instead of 174 ms
(benchmarks/trial_storage.py; docs/benchmarks.md).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import zipfile
from collections.abc import Collection, Mapping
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


TRIAL_FORMAT = "dilic.trial"
TRIAL_VERSION = 1
TRIAL_DTYPES = ("float32", "float64")  # what a trial's float series may be stored as
_ZSTD_LEVEL = 3
_FLOAT_CODEC, _RAW_CODEC = "delta2+shuffle+zstd", "zstd"


def _twice_differenced(ints: np.ndarray) -> np.ndarray:
    out = ints.copy()
    for _ in range(2):
        out[1:] = out[1:] - out[:-1]  # integer arithmetic wraps: exactly undone by summing
    return out


def trial_bytes(arrays: Mapping[str, np.ndarray], dtype: str = "float32", exact: Collection[str] = ()) -> bytes:
    """A trial file holding ``arrays``, every float array stored as ``dtype`` (float32:
    the nearest float32 of each number, 6e-8 of it at most; float64: exact), but those
    named in ``exact``, stored as float64 whatever ``dtype``."""
    import zstandard

    if dtype not in TRIAL_DTYPES:
        raise ValueError(f"trial dtype {dtype!r}: give one of {', '.join(TRIAL_DTYPES)}")
    cctx = zstandard.ZstdCompressor(level=_ZSTD_LEVEL, write_checksum=True)
    index, members = [], []
    for name, arr in arrays.items():
        a = np.asarray(arr)
        spec: dict = {"name": name}
        if a.dtype.kind == "f":
            # the digest of the numbers as computed: two files are equal exactly when those are
            spec["sha256"] = hashlib.sha256(np.ascontiguousarray(a, dtype="<f8")).hexdigest()  # no copy
            stored = "float64" if name in exact else dtype
            with np.errstate(over="ignore"):  # past float32's range (a diverging trial): +-inf
                a = np.array(a, dtype=np.dtype(stored).newbyteorder("<"), order="C")  # 0-d stays 0-d
            ints = a.view(f"<i{a.itemsize}")
            y = _twice_differenced(ints) if a.ndim else ints
            column_major = y.reshape(-1, order="F").view(np.uint8)  # each joint's series together
            data, codec = column_major.reshape(-1, a.itemsize).T.tobytes(), _FLOAT_CODEC
        elif a.dtype.kind in "iub":
            a = np.array(a, dtype=a.dtype.newbyteorder("<"), order="C")
            data, codec = a.tobytes(), _RAW_CODEC
        else:
            raise TypeError(f"trial array {name}: dtype {a.dtype} cannot be stored (numbers only)")
        index.append({**spec, "dtype": a.dtype.str, "shape": list(a.shape), "codec": codec})
        members.append((name, cctx.compress(data)))
    head = {"format": TRIAL_FORMAT, "version": TRIAL_VERSION, "arrays": index}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as z:
        for name, data in [("index.json", json.dumps(head, indent=1).encode()), *members]:
            z.writestr(zipfile.ZipInfo(name if name == "index.json" else f"{name}.zst", date_time=_EPOCH), data)
    return buf.getvalue()


def save_trial(path: str | Path, arrays: Mapping[str, np.ndarray], dtype: str = "float32",
               exact: Collection[str] = ()) -> None:
    atomic_write_bytes(path, trial_bytes(arrays, dtype, exact))


def read_trial(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a trial file; float series as float64 (the float32 stored, widened exactly)."""
    import zstandard

    dctx = zstandard.ZstdDecompressor()
    with zipfile.ZipFile(path) as z:
        head = json.loads(z.read("index.json"))
        if head.get("format") != TRIAL_FORMAT or head.get("version") != TRIAL_VERSION:
            raise ValueError(f"{path}: not a version-{TRIAL_VERSION} {TRIAL_FORMAT} file; a newer dilic wrote it?")
        out = {}
        for spec in head["arrays"]:
            dt, shape = np.dtype(spec["dtype"]), tuple(spec["shape"])
            data = dctx.decompress(z.read(f"{spec['name']}.zst"))
            if spec["codec"] == _FLOAT_CODEC:
                y = np.frombuffer(data, np.uint8).reshape(dt.itemsize, -1).T.copy().view(f"<i{dt.itemsize}")
                y = y.reshape(shape, order="F")
                if y.ndim:
                    for _ in range(2):
                        y = np.cumsum(y, axis=0, dtype=y.dtype)
                out[spec["name"]] = np.ascontiguousarray(y.view(dt), dtype=np.float64).reshape(shape)
            elif spec["codec"] == _RAW_CODEC:
                out[spec["name"]] = np.frombuffer(data, dt).reshape(shape).astype(dt.newbyteorder("="))
            else:
                raise ValueError(f"{path}: array {spec['name']} has codec {spec['codec']!r}, which this dilic "
                                 "cannot read")
        return out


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


def _profile_arrays(prefix: str, p: Profiles) -> dict[str, np.ndarray]:
    """A checkpoint's arrays of one set of profiles (read back by load_checkpoint's ``profiles``)."""
    arrays = {prefix + k: v for k, v in p.arrays().items()}
    arrays[prefix + "reach"] = np.array(p.reach)
    if p.pose is not None:
        arrays[prefix + "pose"] = p.pose
    return arrays


def save_checkpoint(path: str | Path, cp: Checkpoint) -> None:
    arrays = {"iteration": np.array(cp.iteration), "run": np.array(cp.run), **_profile_arrays("", cp.profiles)}
    if cp.before is not None:
        arrays.update(_profile_arrays("before/", cp.before))
    save_npz(path, arrays, compress=False)


def load_checkpoint(path: str | Path) -> Checkpoint | None:
    """The checkpoint at ``path``, or None when there is none."""
    try:
        with np.load(path) as z:
            def profiles(prefix: str) -> Profiles:
                arrays = {k: z[prefix + k].copy() for k in ("alpha", "theta", "sigma", "r")}
                # a checkpoint from before reach was kept: take every sample as reached
                reach = int(z[prefix + "reach"]) if prefix + "reach" in z.files else len(arrays["alpha"])
                pose = z[prefix + "pose"].copy() if prefix + "pose" in z.files else None
                return Profiles(**arrays, reach=reach, pose=pose)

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
