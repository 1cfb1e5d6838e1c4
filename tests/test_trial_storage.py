"""Trial files (trials/trial-KKKK.zip): what is stored, how exactly, how small, and that a
folder of an earlier dilic and a resumed run read and go on as they started."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from dilic.agents.results import ResultsWriter, read
from dilic.agents.results.storage import npz_bytes, read_trial, trial_bytes
from dilic.agents.services.simulate import simulate

from .conftest import as_stored, experiment

ODD = np.array([np.nan, -0.0, 0.0, np.inf, -np.inf, 1e-300, 5e-324, -2.5e38, 3.0, 1e39])


def arrays(rng) -> dict[str, np.ndarray]:
    walk = np.cumsum(rng.standard_normal((3000, 3)) * 1e-3, axis=0)  # smooth, as a trial's series are
    return {"iteration": np.array(7), "t": np.arange(3000) * 0.001, "a/q": walk, "a/odd": ODD,
            "a/wide": rng.standard_normal((50, 4)) * 1e200, "a/none": np.zeros((0, 2)), "a/one": np.array(2.5),
            "a/fortran": np.asfortranarray(rng.standard_normal((40, 3))), "a/base": np.array([1, -5], dtype=np.int64)}


def test_float64_trials_keep_every_bit(rng, tmp_path):
    a = arrays(rng)
    (tmp_path / "t.zip").write_bytes(trial_bytes(a, "float64"))
    back = read_trial(tmp_path / "t.zip")
    assert list(back) == list(a)
    for k, v in a.items():
        assert back[k].dtype == (np.float64 if v.dtype.kind == "f" else np.int64) and back[k].shape == v.shape, k
        assert back[k].tobytes() == np.ascontiguousarray(v).tobytes(), k  # NaN, -0.0, subnormals included


def test_float32_trials_keep_each_numbers_nearest_float32_and_the_names_kept_exact_all_of_theirs(rng, tmp_path):
    a = arrays(rng)
    (tmp_path / "t.zip").write_bytes(trial_bytes(a, "float32", exact={"t"}))
    back = read_trial(tmp_path / "t.zip")
    with np.errstate(over="ignore"):  # 1e39 and 1e200 are past float32's range: inf, as numpy rounds them
        for k, v in a.items():
            if v.dtype.kind != "f":
                np.testing.assert_array_equal(back[k], v)
            elif k == "t":
                assert back[k].tobytes() == v.tobytes()
            else:
                assert back[k].dtype == np.float64 and back[k].shape == v.shape, k
                assert back[k].tobytes() == as_stored(v).tobytes(), k
    assert not np.array_equal(back["a/q"], a["a/q"])  # (float32 is not float64)
    assert back["a/odd"][-1] == np.inf and np.signbit(back["a/odd"][1])


def test_equal_files_mean_equal_float64_numbers_even_when_stored_as_float32(rng):
    # the byte-for-byte checks across engines and transports compare float32 files: one
    # ulp of float64, lost in float32, still makes the files differ (each array's sha256)
    a = arrays(rng)
    b = {**a, "a/q": a["a/q"].copy()}
    b["a/q"][1000, 1] = np.nextafter(b["a/q"][1000, 1], np.inf)
    assert np.array_equal(as_stored(a["a/q"]), as_stored(b["a/q"]))
    assert trial_bytes(a) == trial_bytes(dict(a))
    assert trial_bytes(a) != trial_bytes(b)


def test_a_trial_file_says_what_it_holds_and_refuses_what_it_cannot_store(rng, tmp_path):
    path = tmp_path / "t.zip"
    path.write_bytes(trial_bytes(arrays(rng)))
    with zipfile.ZipFile(path) as z:
        assert all(i.compress_type == zipfile.ZIP_STORED for i in z.infolist())
        head = json.loads(z.read("index.json"))
    assert head["format"] == "dilic.trial" and head["version"] == 1
    q = next(s for s in head["arrays"] if s["name"] == "a/q")
    assert q["dtype"] == "<f4" and q["shape"] == [3000, 3] and q["codec"] == "delta2+shuffle+zstd"
    assert len(q["sha256"]) == 64
    with pytest.raises(TypeError, match="a/s: dtype <U1 cannot be stored"):
        trial_bytes({"a/s": np.array(["x"])})
    with pytest.raises(ValueError, match="give one of float32, float64"):
        trial_bytes({}, "float16")
    head["version"] = 2
    with zipfile.ZipFile(tmp_path / "new.zip", "w") as z:
        z.writestr("index.json", json.dumps(head))
    with pytest.raises(ValueError, match="not a version-1 dilic.trial file"):
        read_trial(tmp_path / "new.zip")


def test_a_default_trial_of_the_papers_experiment_takes_under_half_a_megabyte(tmp_path):
    # issue 22: 50 trials in at most 30 MB (the float64 .npz took 3.0 MB a trial, 139 MB a run)
    exp = experiment("iterations=1", 'trial_length={kind="fixed"}')
    simulate(experiment=exp, out=tmp_path / "f32")
    simulate(experiment=exp, out=tmp_path / "f64", trial_dtype="float64")
    small, exact = (tmp_path / "f32" / "trials" / "trial-0001.zip"), (tmp_path / "f64" / "trials" / "trial-0001.zip")
    assert small.stat().st_size < 0.5e6, small.stat().st_size  # 12000 samples, two agents
    assert exact.stat().st_size > 3 * small.stat().st_size  # float64's low bits do not pack
    t32, t64 = read(tmp_path / "f32").trial(1), read(tmp_path / "f64").trial(1)
    for k in t64:
        np.testing.assert_array_equal(t32[k], t64[k] if k == "t" or t64[k].dtype.kind != "f" else as_stored(t64[k]))


def ctrl_c_after(k: int):
    """An on_trial that interrupts the run as Ctrl-C would, once trial k is recorded."""
    def on_trial(result, rows):
        if result.iteration == k:
            raise KeyboardInterrupt
    return on_trial


def test_a_resumed_run_goes_on_with_the_trial_dtype_and_keep_trials_it_started_with(tmp_path):
    exp = experiment("iterations=5", "dt=0.002", "T=1.0", 'trial_length={kind="fixed"}')
    with pytest.raises(KeyboardInterrupt):
        simulate(experiment=exp, out=tmp_path / "cut", keep_trials=3, trial_dtype="float64",
                 on_trial=ctrl_c_after(2))
    writer = ResultsWriter.resume(tmp_path / "cut")
    assert (writer.keep_trials, writer.trial_dtype) == (3, "float64")
    simulate(experiment=exp, resume=writer)
    simulate(experiment=exp, out=tmp_path / "whole", keep_trials=3, trial_dtype="float64")
    names = sorted(p.name for p in (tmp_path / "cut" / "trials").iterdir())
    assert names == ["trial-0001.zip", "trial-0004.zip", "trial-0005.zip"]
    for name in names:
        assert (tmp_path / "cut" / "trials" / name).read_bytes() == (tmp_path / "whole" / "trials" / name).read_bytes()


def test_a_folder_of_an_earlier_dilic_reads_and_resumes_with_float64_trials(tmp_path):
    # before trial files were zstd'd: trials/trial-KKKK.npz (float64), a run record without
    # keep_trials and trial_dtype
    exp = experiment("iterations=3", "dt=0.002", "T=1.0", 'trial_length={kind="fixed"}')
    with pytest.raises(KeyboardInterrupt):
        simulate(experiment=exp, out=tmp_path, trial_dtype="float64", on_trial=ctrl_c_after(1))
    new = read(tmp_path).trial(1)
    (tmp_path / "trials" / "trial-0001.npz").write_bytes(npz_bytes(new))
    (tmp_path / "trials" / "trial-0001.zip").unlink()
    manifest = tmp_path / "manifest.jsonl"
    lines = manifest.read_text().splitlines()
    head = json.loads(lines[0])
    del head["keep_trials"], head["trial_dtype"]
    manifest.write_text("\n".join([json.dumps(head), *lines[1:]]) + "\n")
    old = read(tmp_path)
    assert old.has_trial(1) and not old.has_trial(2)
    assert {k: v.tobytes() for k, v in old.trial(1).items()} == {k: v.tobytes() for k, v in new.items()}
    writer = ResultsWriter.resume(tmp_path)
    assert (writer.keep_trials, writer.trial_dtype) == (1, "float64")
    simulate(experiment=exp, resume=writer)
    assert sorted(p.name for p in (tmp_path / "trials").iterdir()) == [
        "trial-0001.npz", "trial-0002.zip", "trial-0003.zip"]
    with pytest.raises(FileNotFoundError):
        read(tmp_path).trial(4)


def test_an_unknown_trial_dtype_is_refused_before_anything_starts(tmp_path):
    from typer.testing import CliRunner

    from dilic.cli.main import app

    for command in ("simulate", "run", "coordinator"):
        res = CliRunner().invoke(app, [command, "--trial-dtype", "float16", "--out", str(tmp_path / command)])
        assert res.exit_code == 2, (command, res.output)
        assert "float16" in res.output and "float32" in res.output and "float64" in res.output, res.output
        assert not (tmp_path / command).exists()
