"""Recordings of the ros2 profile (``--profile ros2``): what ROS 2's readers open.

Each file is read with the two readers a ROS 2 lab uses outside ROS: rosbags'
AnyReader and mcap-ros2-support's decoder. Their JointState numbers must be the
JSON recording's (the same run recorded by both profiles at once), the metrics
the run's own, and `dilic replay` must play the same messages from either file.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dilic.agents import results
from dilic.agents.results import metrics_csv, recording
from dilic.agents.services.simulate import simulate
from dilic.agents.transport.bus import InMemoryBus
from dilic.cli.main import app

from .conftest import SHORT, cli_overrides, experiment
from .procs import free_port, wait_until

pytest.importorskip("mcap")
pytest.importorskip("rosbags", reason="the ros2 extra (rosbags): pip install -e '.[ros2]'")
pytest.importorskip("mcap_ros2", reason="the ros2 extra (mcap-ros2-support): pip install -e '.[ros2]'")

JOINT_STATE = "sensor_msgs/msg/JointState"
runner = CliRunner()


def joint_states_rosbags(path: Path) -> dict[str, list[tuple]]:
    """topic -> [(log time, stamp ns, names, position, velocity, effort)] with rosbags' AnyReader."""
    from rosbags.highlevel import AnyReader

    out: dict[str, list[tuple]] = {}
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.msgtype == JOINT_STATE]
        for conn, t, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            out.setdefault(conn.topic, []).append(
                (t, m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, list(m.name), list(m.position),
                 list(m.velocity), list(m.effort)))
    return out


def joint_states_mcap_ros2(path: Path) -> dict[str, list[tuple]]:
    """The same with mcap-ros2-support's decoder (the reader Foxglove's docs show)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list[tuple]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, message, m in reader.iter_decoded_messages(log_time_order=True):
            if schema.name != JOINT_STATE:
                continue
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            out.setdefault(channel.topic, []).append(
                (message.log_time, m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, list(m.name),
                 list(m.position), list(m.velocity), list(m.effort)))
    return out


READERS = {"rosbags": joint_states_rosbags, "mcap-ros2-support": joint_states_mcap_ros2}


def json_states(path: Path) -> dict[int, list[tuple]]:
    """agent -> [(log time, q, q', tau)] of a JSON-profile recording, read as plain MCAP and JSON."""
    from mcap.reader import make_reader

    out: dict[int, list[tuple]] = {}
    with open(path, "rb") as f:
        for _, channel, m in make_reader(f).iter_messages(log_time_order=True):
            data = json.loads(m.data)
            if data["kind"] == "state":
                out.setdefault(data["agent"], []).append((m.log_time, data["q"], data["qd"], data["tau"]))
    return out


def both_profiles(tmp_path, *overrides, stop_at=None):
    """A short run of the paper's pair recorded by two recorders at once: JSON and ros2."""
    exp = experiment("dt=0.002", "T=1.0", *overrides)
    bus = InMemoryBus()
    as_json = recording.Recorder(tmp_path / "json.mcap", exp.name, bus, experiment=exp)
    as_ros2 = recording.Recorder(tmp_path / "ros2.mcap", exp.name, bus, experiment=exp, profile="ros2")
    simulate(experiment=exp, out=tmp_path / "run", bus=bus, engine="services", stop_at=stop_at)
    as_json.close()
    as_ros2.close()
    return exp, as_json, as_ros2


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ros2")
    exp, as_json, as_ros2 = both_profiles(tmp, "iterations=3", 'trial_length={kind="uniform", low=0.5, high=1.0}',
                                          stop_at=lambda k: 200 if k == 2 else None)
    return tmp, exp, as_json, as_ros2


@pytest.mark.parametrize("reader", READERS)
def test_a_ros2_recordings_joint_states_are_the_json_recordings_numbers(reader, recorded):
    """Each agent's states as sensor_msgs/msg/JointState on /dilic/<experiment>/agent_<i>/joint_states:
    the stamp the simulated time the JSON recording logs, the two-link arm's joint names,
    position q, velocity q' and effort (the torque held up to the state) bit for bit."""
    tmp, exp, _, _ = recorded
    states = READERS[reader](tmp / "ros2.mcap")
    expected = json_states(tmp / "json.mcap")
    assert sorted(states) == [f"/dilic/paper/agent_{i}/joint_states" for i in (1, 2)]
    for i in (1, 2):
        got = states[f"/dilic/paper/agent_{i}/joint_states"]
        assert len(got) == len(expected[i]) > exp.samples  # every state of the three trials
        for (log_time, stamp, names, q, qd, effort), (json_time, json_q, json_qd, tau) in zip(got, expected[i]):
            assert log_time == stamp == json_time
            assert names == ["joint1", "joint2"]
            assert q == json_q and qd == json_qd and effort == tau  # the same doubles: CDR and JSON keep every bit
        assert sum(1 for g in got if g[5] == []) == 3  # no torque before a trial's first sample, of three


@pytest.mark.parametrize("reader", READERS)
def test_a_ros2_recording_is_ros2_msg_schemas_and_cdr_of_standard_types_only(reader, recorded):
    tmp, _, as_json, _ = recorded
    if reader == "rosbags":
        from rosbags.highlevel import AnyReader

        with AnyReader([tmp / "ros2.mcap"]) as r:
            types = {c.topic: c.msgtype for c in r.connections}
            # every message decodes with the definitions the file carries, none of ours installed
            for conn, _, raw in r.messages():
                r.deserialize(raw, conn.msgtype)
    else:
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        with open(tmp / "ros2.mcap", "rb") as f:
            types = {c.topic: s.name for s, c, _, _ in
                     make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()}
    assert set(types.values()) == {"sensor_msgs/msg/JointState", "std_msgs/msg/String", "std_msgs/msg/Float64"}
    assert types["/dilic/paper/trial/start"] == types["/dilic/paper/agent_2/report"] == "std_msgs/msg/String"
    assert types["/dilic/paper/metrics"] == "std_msgs/msg/String"
    assert types["/dilic/paper/agent_1/metrics/gamma_rms"] == "std_msgs/msg/Float64"


def test_a_ros2_recording_holds_each_trials_metrics_as_the_run_wrote_them(recorded):
    """/dilic/<experiment>/metrics: the trial's metrics.csv rows as JSON; each numeric
    column per agent as a Float64, at the trial's end; and recorded_metrics on the ros2
    file alone gives the run's metrics.csv, the stopped trial's too."""
    from rosbags.highlevel import AnyReader

    tmp, exp, _, _ = recorded
    csv = (tmp / "run" / "metrics.csv").read_text()
    assert metrics_csv(recording.recorded_metrics(tmp / "ros2.mcap")) == csv
    rows, columns = [], {}
    with AnyReader([tmp / "ros2.mcap"]) as r:
        for conn, t, raw in r.messages(connections=[c for c in r.connections if "metrics" in c.topic]):
            m = r.deserialize(raw, conn.msgtype)
            if conn.topic == "/dilic/paper/metrics":
                rows += json.loads(m.data)
            else:
                columns.setdefault(conn.topic, []).append((t, m.data))
    assert metrics_csv(rows) == csv
    assert "stopped" in rows[2]["status"] and rows[2]["samples"] == 200
    ns = lambda k, s: round(((k - 1) * exp.samples + s) * exp.dt * 1e9)  # noqa: E731
    for i in (1, 2):
        mine = [row for row in rows if row["agent"] == i]
        assert columns[f"/dilic/paper/agent_{i}/metrics/gamma_rms"] == [
            (ns(row["iteration"], row["samples"]), row["gamma_rms"]) for row in mine]
        assert [v for _, v in columns[f"/dilic/paper/agent_{i}/metrics/tau_l2"]] == [row["tau_l2"] for row in mine]


def test_a_replay_of_a_ros2_recording_publishes_the_json_recordings_messages(recorded):
    """`dilic replay` of either profile: the same keys, messages and times."""
    tmp, _, as_json, as_ros2 = recorded
    played = {}
    for profile in ("json", "ros2"):
        bus = InMemoryBus(log=[])
        times = []
        n = recording.replay(tmp / f"{profile}.mcap", bus, speed=1e6, on_message=lambda r: times.append(r.time_ns))
        played[profile] = (n, [(k, recording.to_json(m)) for k, m in bus.log], times)
    assert played["ros2"] == played["json"]
    assert played["ros2"][0] == as_ros2.messages == as_json.messages


def test_a_plain_record_without_the_experiment_names_the_joints_from_the_states(tmp_path):
    """A `dilic record` knows no experiment: the simulated time of the trial starts it
    sees, and joint names by position."""
    exp = experiment("iterations=1", "dt=0.002", "T=0.5", 'trial_length={kind="fixed"}')
    bus = InMemoryBus()
    plain = recording.Recorder(tmp_path / "plain.mcap", exp.name, bus, profile="ros2")
    simulate(experiment=exp, bus=bus, engine="services")
    plain.close()
    for reader in READERS.values():
        states = reader(tmp_path / "plain.mcap")
        got = states["/dilic/paper/agent_1/joint_states"]
        assert len(got) == exp.samples and all(names == ["joint1", "joint2"] for _, _, names, *_ in got)
        assert all(t == stamp for t, stamp, *_ in got)
        assert [t for t, *_ in got] == [round(s * exp.dt * 1e9) for s in range(exp.samples)]  # trial 1's samples


def test_a_trial_whose_report_never_came_gets_the_others_metrics_and_a_warning_naming_the_agent(tmp_path, caplog):
    """A recorder (or `dilic ros2`) that never got agent 2's last report still writes
    that trial's metrics, of agent 1 alone, when it closes, and says whose is missing."""
    from dilic.protocol.messages import AgentReport

    exp = experiment("iterations=2", "dt=0.002", "T=0.5", 'trial_length={kind="fixed"}')
    team, seen = InMemoryBus(), InMemoryBus()  # the recorder sees what the team sends, but that report

    def forward(key, msg):
        if not (isinstance(msg, AgentReport) and msg.agent == 2 and msg.iteration == 2):
            seen.publish(key, msg)
            seen.poll()

    team.subscribe(f"dilic/{exp.name}/**", forward)
    rec = recording.Recorder(tmp_path / "ros2.mcap", exp.name, seen, experiment=exp, profile="ros2")
    simulate(experiment=exp, out=tmp_path / "run", bus=team, engine="services")
    with caplog.at_level("WARNING"):
        rec.close()
    assert [r.getMessage() for r in caplog.records if "no report" in r.getMessage()] == [
        "trial 2: no report came from agent 2: its metrics are of the others only"]
    want = [r for r in results.read(tmp_path / "run").rows if (r["iteration"], r["agent"]) != (2, 2)]
    got = recording.recorded_metrics(tmp_path / "ros2.mcap")
    assert metrics_csv(got) == metrics_csv(want) and len(want) == 3


def test_ros2_topic_names_are_valid_for_any_experiment_name():
    from dilic.agents.results.ros2_profile import topic

    assert topic("dilic/paper/agent/12/joint_states") == "/dilic/paper/agent_12/joint_states"
    assert topic("dilic/2-arm.team/trial/start") == "/dilic/_2_arm_team/trial/start"
    assert topic("dilic/paper/control/end") == "/dilic/paper/control/end"


def test_a_missing_ros2_extra_is_one_line_naming_the_fix_before_anything_starts(tmp_path, monkeypatch):
    """Without rosbags, `--profile ros2` on run, coordinator and record, and `dilic replay`
    of a ros2 file, say in one line what to install; no results folder, no file."""
    both_profiles(tmp_path, "iterations=1", 'trial_length={kind="fixed"}')
    monkeypatch.setitem(sys.modules, "rosbags", None)  # what `import rosbags...` meets without the extra
    monkeypatch.setitem(sys.modules, "rosbags.typesys", None)
    fix = "--profile ros2 needs the ros2 extra (rosbags): pip install 'dilic[ros2]' (from a clone: make install)"
    for command in ("run", "coordinator"):
        out = tmp_path / f"{command}-out"
        res = runner.invoke(app, [command, *SHORT, "--record", str(tmp_path / "x.mcap"), "--profile", "ros2",
                                  "--out", str(out)])
        assert res.exit_code == 2 and res.output.strip().splitlines() == [f"error: {fix}"], (command, res.output)
        assert not out.exists() and not (tmp_path / "x.mcap").exists()
    res = runner.invoke(app, ["record", "--out", str(tmp_path / "x.mcap"), "--profile", "ros2"])
    assert res.exit_code == 2 and res.output.strip().splitlines() == [f"error: {fix}"], res.output
    assert not (tmp_path / "x.mcap").exists()
    res = runner.invoke(app, ["replay", str(tmp_path / "ros2.mcap"), "--listen", f"tcp/127.0.0.1:{free_port()}"])
    assert res.exit_code == 2 and res.output.strip().splitlines() == [f"error: {fix}"], res.output


def test_a_profile_that_is_not_one_or_has_no_file_is_refused_in_one_line(tmp_path):
    res = runner.invoke(app, ["run", *SHORT, "--record", str(tmp_path / "x.mcap"), "--profile", "ros1",
                              "--out", str(tmp_path / "out")])
    assert res.exit_code == 2 and res.output.strip().splitlines() == ["error: --profile ros1: give one of json, ros2"]
    res = runner.invoke(app, ["coordinator", *SHORT, "--profile", "ros2", "--out", str(tmp_path / "out")])
    assert res.exit_code == 2 and "give --record FILE too" in res.output, res.output
    assert not (tmp_path / "out").exists()


def test_dilic_run_records_ros2_and_dilic_record_records_its_replay_as_ros2(procs, tmp_path):
    """`dilic run --record F --profile ros2`: F opens in both readers with the run's q and
    q' (its trial files, which the JSON recording's states hold) on the simulated time,
    and recomputes its metrics.csv. `dilic replay F` over Zenoh to a `dilic record
    --profile ros2`: the replay sends F's messages again (either profile plays), and the
    recorder's file, on its own clock, holds the same joint states."""
    from dilic.agents import config

    # trials of 0.15-0.3 s: each report fits one Zenoh batch, unchunked (on a loaded machine
    # a chunked report was seen lost with either profile: the transport's matter, not this test's)
    args = ["--iterations", "3", "--dt", "0.002", "--set", "T=0.3", "--set",
            'trial_length={kind="uniform", low=0.15, high=0.3}']
    run = procs.start("run", *args, "--no-plots", "--trial-dtype", "float64", "--out", str(tmp_path / "run"),
                      "--record", str(tmp_path / "run.mcap"), "--profile", "ros2", name="run")
    assert procs.wait(run, 180) == 0, procs.log(run)
    exp = config.load(None, cli_overrides(args))
    ns = lambda k, s: round(((k - 1) * exp.samples + s) * exp.dt * 1e9)  # noqa: E731
    trials = {k: results.read(tmp_path / "run").trial(k) for k in (1, 2, 3)}

    def same_joint_states(name: str, simulated: bool) -> None:
        for reader in READERS.values():
            states = reader(tmp_path / name)
            for i in (1, 2):
                got = states[f"/dilic/paper/agent_{i}/joint_states"]
                q = np.concatenate([trials[k][f"agent{i}/q"] for k in trials])
                qd = np.concatenate([trials[k][f"agent{i}/qd"] for k in trials])
                assert len(got) == len(q), (name, i)
                assert [g[3] for g in got] == q.tolist() and [g[4] for g in got] == qd.tolist(), (name, i)
                assert all(g[2] == ["joint1", "joint2"] for g in got)
                if simulated:
                    assert [g[1] for g in got] == [ns(k, s) for k in trials
                                                   for s in range(len(trials[k][f"agent{i}/q"]))]

    same_joint_states("run.mcap", simulated=True)
    assert metrics_csv(recording.recorded_metrics(tmp_path / "run.mcap")) == \
        (tmp_path / "run" / "metrics.csv").read_text()

    port = free_port()
    rec = procs.start("record", "--listen", f"tcp/127.0.0.1:{port}", "--out", str(tmp_path / "again.mcap"),
                      "--profile", "ros2", "--duration", "60", name="record")
    wait_until(lambda: "recording dilic/paper/**" in procs.log(rec), 30, "the recorder to subscribe")
    play = procs.start("replay", str(tmp_path / "run.mcap"), "--connect", f"tcp/127.0.0.1:{port}", "--speed", "2",
                       name="replay")
    assert procs.wait(play, 60) == 0, procs.log(play)
    sent = [(r.key, recording.to_json(r.message)) for r in recording.read(tmp_path / "run.mcap")[1]]
    assert re.search(rf"replayed {len(sent)} messages", procs.log(play)), procs.log(play)
    assert procs.wait(rec, 60) == 0, procs.log(rec)  # it stops at the replayed end of the experiment
    heard = [(r.key, recording.to_json(r.message)) for r in recording.read(tmp_path / "again.mcap")[1]]
    first = next(j for j, (k, _) in enumerate(sent) if k.endswith("/trial/start"))
    # from the first trial's start on, every message in order (what went at once before it
    # may precede the replay's link to the recorder)
    assert heard[-(len(sent) - first):] == sent[first:]
    same_joint_states("again.mcap", simulated=False)


def test_a_urdf_arms_joint_states_carry_its_urdfs_joint_names(tmp_path):
    """The names come from the experiment's arm: a URDF's joints in use (here the
    three-link example's, renamed), not their positions."""
    from dilic.agents import config
    from dilic.protocol.messages import AgentState

    examples = Path(__file__).parent.parent / "examples"
    urdf = (examples / "arms" / "three_link.urdf").read_text()
    for j, name in enumerate(("shoulder", "elbow", "wrist"), 1):
        urdf = urdf.replace(f'<joint name="joint{j}"', f'<joint name="{name}"')
    (tmp_path / "renamed.urdf").write_text(urdf)
    exp = config.load(examples / "three_link.toml", [f'arm.urdf="{tmp_path / "renamed.urdf"}"'])
    bus = InMemoryBus()
    rec = recording.Recorder(tmp_path / "urdf.mcap", exp.name, bus, experiment=exp, profile="ros2")
    bus.publish(f"dilic/{exp.name}/agent/2/state", AgentState(
        experiment=exp.name, iteration=1, nonce=1, sample=3, agent=2, q=[0.1, 0.2, 0.3], qd=[0.4, 0.5, 0.6],
        tau_l=[0.0] * 3, gamma_hat=[0.0] * 3))
    bus.poll()
    rec.close()
    for reader in READERS.values():
        (got,) = reader(tmp_path / "urdf.mcap")["/dilic/three_link/agent_2/joint_states"]  # "three-link": no - in ROS 2
        assert got[1:] == (round(3 * exp.dt * 1e9), ["shoulder", "elbow", "wrist"], [0.1, 0.2, 0.3],
                           [0.4, 0.5, 0.6], [])


@pytest.mark.parametrize("command, entry", [("coordinator", "coordinate"), ("run", "run_team")])
def test_profile_reaches_the_coordinators_recorder(command, entry, tmp_path, monkeypatch):
    """`--profile ros2` on run and coordinator is handed to the recorder's entry point
    (the process test above runs `dilic run` for real)."""
    from dilic.agents.errors import DilicError
    from dilic.agents.services import launch

    seen = {}

    def entry_point(**kwargs):
        seen.update(kwargs)
        raise DilicError("stopped by the test")

    monkeypatch.setattr(launch, entry, entry_point)
    listen = ["--listen", f"tcp/127.0.0.1:{free_port()}"] if command == "coordinator" else []
    res = runner.invoke(app, [command, *SHORT, *listen, "--no-plots", "--record", str(tmp_path / "x.mcap"),
                              "--profile", "ros2", "--out", str(tmp_path / "out")])
    assert res.exit_code == 1 and "stopped by the test" in res.output, res.output
    assert seen["record"] == tmp_path / "x.mcap" and seen["record_profile"] == "ros2"
