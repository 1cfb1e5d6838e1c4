"""The MATLAB export, read back by scipy and by a real GNU Octave (a MATLAB user's view)."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from dilic.agents import results
from dilic.agents.results.export import write_mat
from dilic.agents.services.simulate import simulate

from .conftest import experiment

OCTAVE = shutil.which("octave-cli")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A two-trial run of the paper's pair, trials of drawn lengths (S_k < S) and the
    second one stopped at sample 150, and its .mat."""
    tmp = tmp_path_factory.mktemp("export")
    exp = experiment("iterations=2", "dt=0.002", "T=1.0", 'trial_length={kind="uniform", low=0.5, high=1.0}')
    # float64 trials: the file's gamma recomputes from its q to rounding (float32 would give 1e-7)
    simulate(experiment=exp, out=tmp / "run", stop_at=lambda k: 150 if k == 2 else None, trial_dtype="float64")
    write_mat(results.read(tmp / "run"), tmp / "run.mat")
    return exp, tmp


def test_the_mat_holds_the_experiment_as_doubles_and_a_time_for_every_series(exported):
    from scipy.io import loadmat

    exp, tmp = exported
    m = loadmat(tmp / "run.mat", simplify_cells=True)
    assert m["dt"] == exp.dt and m["T"] == exp.T and m["samples"] == exp.samples
    np.testing.assert_array_equal(m["agents"], [1, 2])
    assert m["leaders"] == 1  # one leader: a scalar once loaded with simplify_cells
    np.testing.assert_array_equal(m["edges"], [1, 2, 1.0])
    np.testing.assert_array_equal(m["offsets"], [[0.1, 0.1], [0.2, 0.2]])
    assert m["joints"].tolist() == [["joint1", "joint2"], ["joint1", "joint2"]]
    assert m["units"]["tau_l"] == "rad/s"  # gamma = e' + Lambda e + tau_l adds it to a speed
    x = m["trials"]["k0002"]
    assert type(x["samples_drawn"]) is float and type(x["iteration"]) is float and x["iteration"] == 2.0
    assert len(x["t"]) == len(x["q0"]) == len(x["agent1"]["q"]) == 150
    assert len(x["t_profile"]) == len(x["agent1"]["alpha"]) == exp.samples
    assert type(x["agent2"]["base"]) is float  # scalars load as Python floats, int64 as int


def test_every_series_has_its_unit_and_meaning_and_the_speeds_are_the_angles_rate(exported):
    """Issue 27 item 11, the export's units: every field of a trial and of an agent in it
    has an entry in `units` (or is a count) and one in `meaning`; and what the units
    claim holds where the file alone can show it: q' in rad/s is the rate of q in rad over
    t in s (a central difference of the 2 ms samples, to 1 %), and gamma, delta and tau_l
    add up as speeds (the Octave test recomputes gamma from them)."""
    from scipy.io import loadmat

    _, tmp = exported
    m = loadmat(tmp / "run.mat", simplify_cells=True)
    units, meaning = m["units"], m["meaning"]
    counts = {"iteration", "samples_drawn", "base"}  # numbers of trials or samples: no unit
    trial = m["trials"]["k0001"]
    fields = {f for f in trial if not f.startswith("agent")} | set(trial["agent1"])
    assert fields - counts <= set(units), sorted(fields - counts - set(units))
    assert fields <= set(meaning), sorted(fields - set(meaning))
    assert (units["q"], units["qd"], units["t"], units["gamma"], units["delta"]) == \
        ("rad", "rad/s", "s", "rad/s", "rad/s")
    t, a = trial["t"], trial["agent2"]
    rate = (a["q"][2:] - a["q"][:-2]) / (t[2:] - t[:-2])[:, None]
    np.testing.assert_allclose(rate, a["qd"][1:-1], rtol=0.01, atol=0.01 * np.abs(a["qd"]).max())


def test_octave_reads_every_field_as_a_double_and_recomputes_gamma_from_the_file(exported):
    """GNU Octave, the MATLAB a test can run: every number of the file is a double (its
    int64 arithmetic rounds: int64(1889) * 0.001 is 2), each trial's and each profile's
    time vector fits its series, and gamma = e' + Lambda e + tau_l (eq. 12) comes back
    from the file's own q, q', tau_l, reference, offsets and Lambda."""
    if OCTAVE is None:
        pytest.skip("GNU Octave (octave-cli) is not installed: make install installs it as root "
                    "(apt-get install --no-install-recommends octave)")
    exp, tmp = exported
    script = tmp / "check_export.m"
    script.write_text(OCTAVE_CHECK.replace("MATFILE", str(tmp / "run.mat")))
    done = subprocess.run([OCTAVE, "--quiet", "--norc", "--no-window-system", str(script)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and "export ok" in done.stdout, done.stdout + done.stderr
    said = dict(line.split(" ", 1) for line in done.stdout.splitlines() if " " in line)
    run = results.read(tmp / "run")
    for k in (1, 2):  # samples_drawn * dt in Octave's arithmetic: T_k as drawn
        drawn = int(run.trial(k)["samples_drawn"])
        assert drawn * exp.dt % 1 and float(said[f"k000{k}.length"]) == drawn * exp.dt  # int64 would round it
    assert said["tau_l"] == "rad/s" and said["joints"] == "joint1,joint2"
    assert float(said["gamma_error"]) < 1e-12


OCTAVE_CHECK = r"""
1;
function check_doubles(v, where)
  if isstruct(v)
    f = fieldnames(v);
    for i = 1:numel(f)
      check_doubles(v.(f{i}), [where '.' f{i}]);
    end
  elseif iscell(v)
    for i = 1:numel(v)
      check_doubles(v{i}, sprintf('%s{%d}', where, i));
    end
  elseif isnumeric(v) || islogical(v)
    if ~isa(v, 'double')
      error('%s is %s, not double', where, class(v));
    end
  elseif ~ischar(v)
    error('%s is a %s', where, class(v));
  end
end
function expect(ok, varargin)
  if ~ok
    error(varargin{:});
  end
end
r = load('MATFILE');
check_doubles(r, 'r');
expect(isequal(r.agents', [1 2]) && isequal(r.leaders, 1) && isequal(r.edges, [1 2 1]), 'team as numbers');
expect(r.samples == round(r.T / r.dt), 'samples = T / dt');
printf('tau_l %s\n', r.units.tau_l);
printf('joints %s\n', strjoin(r.joints(1, :), ','));
worst = 0;
names = fieldnames(r.trials);
for n = 1:numel(names)
  x = r.trials.(names{n});
  S_k = rows(x.t);
  expect(max(abs(x.t - (0:S_k - 1)' * r.dt)) < 1e-12, '%s: t is not s dt', names{n});
  expect(rows(x.t_profile) == r.samples, '%s: t_profile has %d rows', names{n}, rows(x.t_profile));
  printf('%s.length %.17g\n', names{n}, x.samples_drawn * r.dt);
  for a = 1:numel(r.agents)
    g = x.(sprintf('agent%d', r.agents(a)));
    expect(rows(g.alpha) == rows(x.t_profile) && rows(g.theta) == rows(x.t_profile), 'profile rows');
    expect(isequal(size(g.q), size(x.q0)) && rows(g.q) == S_k, '%s: q and q0 differ in size', names{n});
    e = g.q - x.q0 - r.offsets(a, :);
    gamma = (g.qd - x.q0d) + x.Lambda' .* e + g.tau_l;
    worst = max(worst, max(abs(gamma(:) - g.gamma(:))) / max(abs(g.gamma(:))));
  end
end
printf('gamma_error %.3g\n', worst);
printf('export ok\n');
"""
