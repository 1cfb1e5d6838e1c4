"""The deployment files load and name what they should."""

from pathlib import Path

import pytest

from dilic.agents.zenoh_bus import session_config

DEPLOY = Path(__file__).parent.parent / "deploy"


@pytest.mark.parametrize("path", sorted((DEPLOY / "zenoh").glob("*.json5")), ids=lambda p: p.name)
def test_zenoh_configs_load(path):
    conf = session_config(zenoh_config=path)
    assert '"enabled":false' in conf.get_json("scouting/multicast").replace(" ", "")


def test_bad_zenoh_config_is_refused(tmp_path):
    from dilic.agents.errors import ConfigError

    with pytest.raises(ConfigError, match="no such file"):
        session_config(zenoh_config=tmp_path / "missing.json5")
    (tmp_path / "bad.json5").write_text("{ mode: ")
    with pytest.raises(ConfigError, match="zenoh configuration"):
        session_config(zenoh_config=tmp_path / "bad.json5")


def test_systemd_units_run_dilic():
    agent = (DEPLOY / "systemd" / "dilic-agent@.service").read_text()
    assert "dilic agent --id %i" in agent and "--checkpoint" in agent
    co = (DEPLOY / "systemd" / "dilic-coordinator.service").read_text()
    assert "dilic coordinator" in co
