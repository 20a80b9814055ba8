"""The shipped multi-host Zenoh configs load, and keep multicast scouting off."""

from importlib import resources

import pytest

from barlift.bus.session import effective, make_config


@pytest.mark.parametrize("name", ["zenoh-multihost-peer.json5", "zenoh-multihost-client.json5"])
def test_multihost_configs_load(name):
    path = resources.files("barlift.deploy") / name
    cfg = effective(make_config(config_file=str(path)))
    assert cfg["scouting"]["multicast"]["enabled"] is False
    assert cfg["connect"]["endpoints"]
