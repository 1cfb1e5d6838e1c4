"""How to store a trial's time series: size, write and read time of each candidate, in one run.

    .venv/bin/python benchmarks/trial_storage.py [--iterations 3] [--repeat 5]
    .venv/bin/python benchmarks/trial_storage.py --end-to-end [--rounds 3]

Runs the paper's experiment (default law, dt = 1 ms) for a few trials (a
`dilic simulate` with float64 trials), takes the last trial's arrays, and
stores them in each candidate format. Prints, per candidate: the bytes, the
median write and read time over --repeat, the largest relative error of a
series read back, and the size of 50 such trials. Issue 22 item 4's targets:
50 trials in at most 30 MB, a run at most 1.3x the time of `--keep-trials 0`.
The figures are recorded in docs/benchmarks.md. The dilic.trial rows are
the format the results folder writes (dilic.agents.results.storage: float bits
differenced twice, column by column, byte-shuffled, zstd); the "delta1" rows
difference once, row by row, on bare bytes, as a first try did.
"""

from __future__ import annotations

import argparse
import io
import statistics
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np



def trial_arrays(iterations: int) -> dict[str, np.ndarray]:
    """The last trial of a `dilic simulate` of the paper's experiment, as the folder holds it."""
    import subprocess

    from dilic.agents.results.folder import read

    out = Path(tempfile.mkdtemp(prefix="dilic-bench-")) / "run"
    subprocess.run([sys.executable, "-m", "dilic.cli.main", "simulate", "--iterations", str(iterations),
                    "--out", str(out), "--no-plots", "--trial-dtype", "float64"], check=True, stdout=subprocess.DEVNULL)
    return read(out).trial(iterations)


def npz(arrays, method, level=None, dtype=None):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=method, compresslevel=level) as z:
        for k, a in arrays.items():
            a = np.asarray(a)
            if dtype is not None and a.dtype == np.float64:
                a = a.astype(dtype)
            m = io.BytesIO()
            np.lib.format.write_array(m, a, allow_pickle=False)
            z.writestr(k + ".npy", m.getvalue())
    return buf.getvalue()


def npz_read(data):
    with np.load(io.BytesIO(data)) as z:
        return {k: z[k] for k in z.files}


def shuffled(arrays, dtype, level, delta=False):
    """Each array as its bytes shuffled (byte planes), optionally integer-delta'd along time, zstd'd."""
    import zstandard

    c = zstandard.ZstdCompressor(level=level)
    parts = []
    for k, a in arrays.items():
        a = np.asarray(a)
        if a.dtype == np.float64 and dtype is not None:
            a = a.astype(dtype)
        raw = a
        if delta and a.dtype.kind == "f" and a.ndim >= 1 and len(a) > 1:
            ints = a.view(np.int32 if a.itemsize == 4 else np.int64)
            raw = np.concatenate([ints[:1], np.diff(ints, axis=0)])
        b = np.ascontiguousarray(raw).view(np.uint8).reshape(-1, a.itemsize).T.tobytes()
        parts.append(c.compress(b))
    return b"".join(parts)


def h5(arrays, dtype, **filters):
    import h5py

    buf = io.BytesIO()
    with h5py.File(buf, "w", track_order=True) as f:
        for k, a in arrays.items():
            a = np.asarray(a)
            if dtype is not None and a.dtype == np.float64:
                a = a.astype(dtype)
            if a.ndim == 0:
                f.create_dataset(k, data=a)
            else:
                f.create_dataset(k, data=a, chunks=a.shape, **filters)
    return buf.getvalue()


def h5_read(data):
    import h5py

    with h5py.File(io.BytesIO(data), "r") as f:
        out = {}
        f.visititems(lambda k, d: out.__setitem__(k, d[()]) if isinstance(d, h5py.Dataset) else None)
        return out


def end_to_end(rounds: int) -> None:
    """`dilic simulate -k 50 --no-plots` with float32 trials, float64 trials and none, interleaved."""
    import shutil
    import subprocess

    modes = {"trials float32 (default)": [], "trials float64": ["--trial-dtype", "float64"],
             "--keep-trials 0": ["--keep-trials", "0"]}
    out = Path(tempfile.mkdtemp(prefix="dilic-bench-")) / "run"
    times: dict[str, list[float]] = {m: [] for m in modes}
    sizes: dict[str, float] = {}
    for r in range(rounds + 1):  # round 0 warms numba's cache and the page cache
        for m, extra in modes.items():
            shutil.rmtree(out, ignore_errors=True)
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "dilic.cli.main", "simulate", "-k", "50", "--no-plots",
                            "--out", str(out), *extra], check=True, stdout=subprocess.DEVNULL)
            if r:
                times[m].append(time.perf_counter() - t0)
            sizes[m] = sum(p.stat().st_size for p in out.rglob("*") if p.is_file()) / 1e6
    base = statistics.median(times["--keep-trials 0"])
    print(f"{'dilic simulate -k 50 --no-plots':32s} {'median s':>9s} {'/ keep 0':>9s} {'folder MB':>10s}  runs (s)")
    for m in modes:
        med = statistics.median(times[m])
        print(f"{m:32s} {med:9.2f} {med / base:9.2f} {sizes[m]:10.1f}  {', '.join(f'{t:.2f}' for t in times[m])}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--end-to-end", action="store_true", help="time whole runs instead (issue 22's 1.3x)")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    if args.end_to_end:
        return end_to_end(args.rounds)
    arrays = trial_arrays(args.iterations)
    no_gamma = {k: v for k, v in arrays.items() if not k.endswith("/gamma")}
    raw = sum(np.asarray(a).nbytes for a in arrays.values())
    print(f"one trial of the paper's experiment: {len(arrays)} arrays, {raw / 1e6:.2f} MB as float64\n")

    try:
        import h5py  # noqa: F401
        import hdf5plugin
    except ImportError:
        hdf5plugin = None
        print("(no HDF5 rows: `pip install h5py hdf5plugin` for them)\n")

    from dilic.agents.results.storage import read_trial, trial_bytes

    def dilic_read(data):
        tmp = Path(tempfile.mkdtemp(prefix="dilic-bench-")) / "t.zip"
        tmp.write_bytes(data)
        return read_trial(tmp)

    cands = {
        "dilic.trial float32 (t float64; default)": (lambda: trial_bytes(arrays, "float32", exact={"t"}),
                                                     dilic_read),
        "dilic.trial float64": (lambda: trial_bytes(arrays, "float64"), dilic_read),
        "npz f64 deflate 6 (before)": (lambda: npz(arrays, zipfile.ZIP_DEFLATED), npz_read),
        "npz f64 deflate 1": (lambda: npz(arrays, zipfile.ZIP_DEFLATED, 1), npz_read),
        "npz f64 stored": (lambda: npz(arrays, zipfile.ZIP_STORED), npz_read),
        "npz f32 deflate 1": (lambda: npz(arrays, zipfile.ZIP_DEFLATED, 1, np.float32), npz_read),
        "npz f32 deflate 6": (lambda: npz(arrays, zipfile.ZIP_DEFLATED, 6, np.float32), npz_read),
        "npz f32 deflate 1, no gamma": (lambda: npz(no_gamma, zipfile.ZIP_DEFLATED, 1, np.float32), npz_read),
        "shuffle+zstd 3 f64": (lambda: shuffled(arrays, None, 3), None),
        "shuffle+zstd 3 f32": (lambda: shuffled(arrays, np.float32, 3), None),
        "delta1+shuffle+zstd 3 f32, rows": (lambda: shuffled(arrays, np.float32, 3, delta=True), None),
        "delta1+shuffle+zstd 3 f32, rows, no gamma": (lambda: shuffled(no_gamma, np.float32, 3, delta=True), None),
    }
    hdf5 = {} if hdf5plugin is None else {
        "hdf5 f64 shuffle+gzip 1": (lambda: h5(arrays, None, shuffle=True, compression="gzip",
                                                compression_opts=1), h5_read),
        "hdf5 f32 shuffle+gzip 1": (lambda: h5(arrays, np.float32, shuffle=True, compression="gzip",
                                                compression_opts=1), h5_read),
        "hdf5 f32 shuffle+gzip 1, no gamma": (lambda: h5(no_gamma, np.float32, shuffle=True, compression="gzip",
                                                          compression_opts=1), h5_read),
        "hdf5 f32 shuffle+zstd 3 (hdf5plugin)": (lambda: h5(arrays, np.float32, **hdf5plugin.Zstd(clevel=3)),
                                                 h5_read),
    }
    cands.update(hdf5)
    print(f"{'candidate':42s} {'MB':>6s} {'write ms':>9s} {'read ms':>8s} {'max rel err':>12s} {'50 trials MB':>13s}")
    for name, (write, reader) in cands.items():
        times, data = [], b""
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            data = write()
            times.append(time.perf_counter() - t0)
        rtimes, err = [], float("nan")
        if reader is not None:
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                back = reader(data)
                rtimes.append(time.perf_counter() - t0)
            err = 0.0
            for k, v in back.items():
                a = np.asarray(arrays[k], dtype=float)
                if a.ndim and a.size:
                    scale = np.maximum(np.abs(a), 1e-300)
                    err = max(err, float(np.max(np.abs(np.asarray(v, dtype=float) - a) / scale)))
        r = f"{statistics.median(rtimes) * 1e3:8.1f}" if rtimes else f"{'-':>8s}"
        print(f"{name:42s} {len(data) / 1e6:6.2f} {statistics.median(times) * 1e3:9.1f} {r} {err:12.2e} "
              f"{50 * len(data) / 1e6:13.1f}")


if __name__ == "__main__":
    main()
