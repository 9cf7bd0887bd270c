"""The site's sections apart from the PLC's: same keys, same files, two readers."""

from __future__ import annotations

import pytest

from plc.config import TurnerConfig, iter_keys, load_config
from siteconf.config import DEFAULT_ORIGIN, ConfigError, SiteConfig, load_site_config

# A configuration as files hold it today: site and PLC sections mixed, in the
# order the defaults used to be printed.
EXISTING = """
[machine]
track_gauge_m = 3.2
[limits]
standstill_mps = 0.02
[limits.drum_on]
max_linear_mps = 0.4
[watchdog]
heartbeat_timeout_s = 0.5
mcu_status_timeout_s = 0.4
panel_timeout_s = 0.6
max_scan_gap_s = 0.4
[runtime]
overrun_fault_count = 25
[can]
interface = "virtual"
channel = "turner-test"
[opcua]
endpoint = "opc.tcp://127.0.0.1:4999"
[uplink]
turner_id = "turner-7"
[lidar]
tilt_deg = 12.0
[route]
speed_mps = 0.7
[guard]
enabled = true
"""

SECTIONS = [
    "machine",
    "limits",
    "stop",
    "supervision",
    "watchdog",
    "e2e",
    "handoff",
    "operator",
    "runtime",
    "can",
    "opcua",
    "comm",
    "uplink",
    "lidar",
    "route",
    "guard",
    "identification",
    "deploy",  # the systemd units (siteconf/deploy.py)
    "metrics",  # the Prometheus endpoints
]


def test_the_keys_are_the_ones_files_hold():
    """Splitting the model moved no key: the same sections, every key under its old name."""
    assert sorted(TurnerConfig.model_fields) == sorted(SECTIONS)
    keys = {key for key, _, _ in iter_keys()}
    # As before the split (checked against main) + identification + deploy (16), metrics (2).
    assert len(keys) == 105 + 5 + 16 + 2
    assert {"machine.track_gauge_m", "limits.drum_on.max_linear_mps", "can.channel"} <= keys
    assert set(SiteConfig.model_fields) < set(TurnerConfig.model_fields)


def test_an_existing_configuration_loads_unchanged_for_both_readers(tmp_path):
    """The PLC reads every section; every other process reads the site's, the same values."""
    path = tmp_path / "turner.toml"
    path.write_text(EXISTING)
    full = load_config(path)
    site = load_site_config(path)
    assert full.machine.track_gauge_m == 3.2 and full.watchdog.heartbeat_timeout_s == 0.5
    assert full.limits.drum_on.max_linear_mps == 0.4 and full.uplink.turner_id == "turner-7"
    for name in SiteConfig.model_fields:
        assert getattr(site, name) == getattr(full, name), name
    assert isinstance(full, SiteConfig)


def test_each_reader_refuses_a_bad_key_of_its_sections(tmp_path):
    """A site key is checked by everyone; a PLC key by the PLC (and `turner config --check`)."""
    bad_site = tmp_path / "site.toml"
    bad_site.write_text("[machine]\ntrack_gauge_m = -1.0\n")
    for load in (load_config, load_site_config):
        with pytest.raises(ConfigError, match="machine.track_gauge_m"):
            load(bad_site)
    bad_plc = tmp_path / "plc.toml"
    bad_plc.write_text("[watchdog]\nheartbeat_timeout = 0.5\n")
    with pytest.raises(ConfigError, match="watchdog.heartbeat_timeout: unknown key"):
        load_config(bad_plc)
    assert load_site_config(bad_plc) == SiteConfig()


def test_one_default_origin():
    import bench.mcu_sim
    import nav.follow

    assert nav.follow.DEFAULT_ORIGIN is DEFAULT_ORIGIN is bench.mcu_sim.DEFAULT_ORIGIN
