"""The deployment files load and name what they should."""

import shutil
import subprocess
from pathlib import Path

import pytest

from dilic.agents.transport.zenoh_bus import session_config


DEPLOY = Path(__file__).parent.parent / "deploy"


@pytest.mark.parametrize("path", sorted((DEPLOY / "zenoh").glob("*.json5")), ids=lambda p: p.name)
def test_zenoh_configs_load(path):
    conf = session_config(zenoh_config=path)
    assert '"enabled":false' in conf.get_json("scouting/multicast").replace(" ", "")


def test_the_low_latency_example_sets_what_dilic_run_lowlatency_sets(tmp_path):
    from dilic.agents.config import Experiment
    from dilic.agents.services.launch import local_team

    example = session_config(zenoh_config=DEPLOY / "zenoh" / "lowlatency.json5")
    flag = session_config(lowlatency=True)  # --lowlatency
    _, run_config, _ = local_team(Experiment(), tmp_path)  # dilic run --lowlatency's own file
    run = session_config(zenoh_config=run_config, lowlatency=True)
    for key in ("transport/unicast/lowlatency", "transport/unicast/qos/enabled", "scouting/gossip"):
        assert example.get_json(key) == run.get_json(key), key
    for key in ("transport/unicast/lowlatency", "transport/unicast/qos/enabled"):
        assert example.get_json(key) == flag.get_json(key), key
    assert example.get_json("transport/unicast/lowlatency") == "true"
    assert example.get_json("scouting/gossip/autoconnect").replace(" ", "") == '{"peer":[]}'  # links by hand


def test_shared_memory_is_off_unless_the_users_own_configuration_sets_it(tmp_path, monkeypatch):
    # dilic sends none, and each session with it on took a counter of a fixed pool at the
    # router (351 of them held everyone out); a file that names it keeps what it says
    monkeypatch.delenv("ZENOH_CONFIG", raising=False)
    assert session_config().get_json("transport/shared_memory/enabled") == "false"
    assert session_config(mode="router").get_json("transport/shared_memory/enabled") == "false"
    own = tmp_path / "own.json5"
    own.write_text('{transport: {shared_memory: {enabled: true}}}')
    assert session_config(zenoh_config=own).get_json("transport/shared_memory/enabled") == "true"
    monkeypatch.setenv("ZENOH_CONFIG", str(own))
    assert session_config().get_json("transport/shared_memory/enabled") == "true"
    other = tmp_path / "other.json5"
    other.write_text('{mode: "peer"}')
    assert session_config(zenoh_config=other).get_json("transport/shared_memory/enabled") == "false"


def test_bad_zenoh_config_is_refused(tmp_path):
    from dilic.agents.errors import ConfigError

    with pytest.raises(ConfigError, match="no such file"):
        session_config(zenoh_config=tmp_path / "missing.json5")
    (tmp_path / "bad.json5").write_text("{ mode: ")
    with pytest.raises(ConfigError, match="--zenoh-config .*bad.json5: ") as err:
        session_config(zenoh_config=tmp_path / "bad.json5")
    assert ".rs:" not in str(err.value) and "Json5Err" not in str(err.value), err.value
    (tmp_path / "endpoint.json5").write_text('{ connect: { endpoints: ["foo"] } }')
    with pytest.raises(ConfigError) as err:
        session_config(zenoh_config=tmp_path / "endpoint.json5")
    assert "Endpoints must be of the form <protocol>/<address>" in str(err.value), err.value
    assert str(err.value).endswith(": foo") and ".rs:" not in str(err.value), err.value
    for flag, kw in (("--connect", "connect"), ("--listen", "listen")):
        with pytest.raises(ConfigError, match=f"^{flag} foo: not an endpoint; give <protocol>/<address>, e.g. tcp/"):
            session_config(**{kw: ["foo"]})


def test_systemd_units_run_dilic():
    agent = (DEPLOY / "systemd" / "dilic-agent@.service").read_text()
    assert "dilic agent --id %i" in agent and "--checkpoint" in agent
    co = (DEPLOY / "systemd" / "dilic-coordinator.service").read_text()
    assert "dilic coordinator" in co and 'coordinator --resume "$RUN"' in co and '--out "$RUN"' in co
    router = (DEPLOY / "systemd" / "dilic-router.service").read_text()
    assert "dilic router --zenoh-config /etc/dilic/router.json5" in router


def test_the_coordinator_unit_starts_a_run_then_resumes_it(tmp_path):
    """The unit's shell line, run with a stand-in for dilic: new folder -> a new run; a folder with a manifest -> --resume."""
    unit = (DEPLOY / "systemd" / "dilic-coordinator.service").read_text()
    line = unit.split("ExecStart=/bin/sh -c ", 1)[1].split("\nStateDirectory", 1)[0].replace("\\\n", "")
    script = line.strip().strip("'").replace("/opt/dilic/.venv/bin/dilic", "echo")
    run = tmp_path / "current"
    first = subprocess.run(["sh", "-c", script], env={"RUN": str(run)}, capture_output=True, text=True, check=True)
    assert first.stdout.startswith(f"coordinator /etc/dilic/experiment.toml --out {run}")
    paced = subprocess.run(["sh", "-c", script], env={"RUN": str(run), "DILIC_COORDINATOR_OPTS": "--paced --hold 30"},
                           capture_output=True, text=True, check=True)
    assert paced.stdout.split()[-3:] == ["--paced", "--hold", "30"]
    run.mkdir()
    (run / "manifest.jsonl").write_text("{}\n")
    again = subprocess.run(["sh", "-c", script], env={"RUN": str(run)}, capture_output=True, text=True, check=True)
    assert again.stdout.startswith(f"coordinator --resume {run}")


SECURE = DEPLOY / "secure"


@pytest.mark.parametrize("path", sorted(SECURE.glob("*/*.json5")), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_locked_down_configs_load(path):
    conf = session_config(zenoh_config=path)
    assert '"enabled":false' in conf.get_json("scouting/multicast").replace(" ", "")


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is needed to make the test certificates")
@pytest.mark.parametrize("auth", ["mtls", "password"])
def test_the_locked_down_examples_are_what_dilic_lockdown_writes(auth, tmp_path):
    """deploy/secure/<auth>/ is `dilic lockdown` for the paper's team (passwords replaced by
    placeholders); `python -m tests.secure_examples` writes them again."""
    from .secure_examples import lockdown, placeholders

    out = lockdown(auth, tmp_path)
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(p.name for p in (SECURE / auth).iterdir())
    for name in names:
        assert placeholders(name, (out / name).read_text()) == (SECURE / auth / name).read_text(), name


def test_the_acl_lets_each_agent_write_only_its_own_keys_and_read_its_neighbours():
    from dilic.protocol.access import access_control, team_roles

    roles = {r.name: r for r in team_roles("x", {1: [2, 4], 2: [1, 3], 3: [2, 4], 4: [3, 1]})}
    a1 = roles["agent-1"]
    assert all(k.startswith("dilic/x/agent/1/") for k in a1.writes)
    assert {k for k in a1.reads if k.endswith("/state")} == {"dilic/x/agent/2/state", "dilic/x/agent/4/state"}
    assert a1.asks == ["dilic/x/agent/1/config", "dilic/x/control/clock"] and a1.serves == []
    assert roles["operator"].writes == [] and roles["operator"].reads == []
    acl = access_control("x", list(roles.values()), "mtls")
    assert acl["default_permission"] == "deny"
    puts = {r["id"]: r["key_exprs"] for r in acl["rules"] if r["messages"] == ["put"] and r["flows"] == ["ingress"]}
    assert puts["agent-3 writes"] == [f"dilic/x/agent/3/{k}" for k in ("state", "hello", "halted", "report", "status")]
    assert {s["id"]: s["cert_common_names"] for s in acl["subjects"]}["agent-3"] == ["agent-3"]


def test_dilic_run_gives_its_coordinator_and_each_agent_a_port_of_its_own(monkeypatch):
    """free_port checks a port free and lets it go, so two draws may give one port; a team's
    ports come from free_ports, no two the same (a full test run saw an agent of `dilic run`
    refused: "cannot listen on tcp/127.0.0.1:11216: the address is in use")."""
    from dilic.agents import config
    from dilic.agents.services import launch
    from dilic.agents.transport import ports

    assert len(set(ports.free_ports(5))) == 5  # the real draws
    draws = iter([11216, 11216, 12000, 12000, 12000, 13000])
    monkeypatch.setattr(ports, "free_port", lambda: next(draws))
    endpoint, _, opts = launch.local_team(config.load(None))  # the paper's pair
    listen = [o[o.index("--listen") + 1] for o in opts.values()]
    assert endpoint == "tcp/127.0.0.1:11216" and listen == ["tcp/127.0.0.1:12000", "tcp/127.0.0.1:13000"]
