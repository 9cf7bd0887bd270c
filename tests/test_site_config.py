"""The site's sections apart from the PLC's: same keys, same files, two readers."""

from __future__ import annotations

import pytest

from dbc import signal_range
from gateway.opcua_contract import CONFIG_WARNING_FLAGS
from plc.config import (
    GUARD_KEY,
    PANEL_CONFIRMATION_KEY,
    TurnerConfig,
    config_from_dict,
    defaults_toml,
    iter_keys,
    load_config,
    startup_warnings,
)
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
    "sensors",  # the sensors' wire (siteconf/sensors.py)
    "record",  # the nodes' MCAP recordings (siteconf/record.py)
]


def test_the_keys_are_the_ones_files_hold():
    """Splitting the model moved no key: the same sections, every key under its old name."""
    assert sorted(TurnerConfig.model_fields) == sorted(SECTIONS)
    keys = {key for key, _, _ in iter_keys()}
    # as before the split + identification + limits.max_blind_travel_m + the guard's
    # clock_tolerance_s, min_range_m, blocked_share + handoff.standstill_timeout_s,
    # e2e.arm_sequence_frames + deploy (15: its guard_lidar went with the frame
    # stream, [sensors.lidar] says where the packets come) , metrics (2) + route.lead_out_m
    # + sensors.lidar (5), sensors.imu (4), sensors.gnss (3), sensors.gnss.ntrip (5)
    # + record.dir
    assert len(keys) == 105 + 5 + 1 + 3 + 2 + 15 + 2 + 1 + 5 + 4 + 3 + 5 + 1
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
    import nav.follow
    import sim.mcu_sim

    assert nav.follow.DEFAULT_ORIGIN is DEFAULT_ORIGIN is sim.mcu_sim.DEFAULT_ORIGIN


# -- plausibility: every timeout bounded by the machine, every band inside its signal


def _refused(data: dict, *keys: str) -> str:
    with pytest.raises(ConfigError) as err:
        config_from_dict(data)
    for key in keys:
        assert key in str(err.value), str(err.value)
    return str(err.value)


@pytest.mark.hazard("H17")
@pytest.mark.parametrize(
    "section, key",
    [
        ("watchdog", "heartbeat_timeout_s"),
        ("watchdog", "mcu_status_timeout_s"),
        ("watchdog", "panel_timeout_s"),
        ("watchdog", "max_scan_gap_s"),
        ("supervision", "track_time_s"),
        ("supervision", "drum_time_s"),
        ("handoff", "disable_timeout_s"),
        ("handoff", "ack_timeout_s"),
    ],
)
def test_a_timeout_meant_in_milliseconds_stops_start_up(section, key):
    """A stale command must not hold AUTO for long: 200 (meant as 200 ms) is
    refused with the key named, and so is 1e6."""
    for value in (200.0, 1e6):
        _refused({section: {key: value}}, f"{section}.{key}")


@pytest.mark.hazard("H17")
def test_the_blind_travel_bound_follows_the_machine():
    """At the defaults (1.0 m/s, stop at 0.8 m/s^2: 0.625 m to stop) a heartbeat
    timeout of 1.3 s travels 1.3 m blind: within the 2 m bound; 1.4 s is not.
    A slower machine may wait longer; a shorter bound refuses the default."""
    assert config_from_dict({"watchdog": {"heartbeat_timeout_s": 1.3, "max_scan_gap_s": 0.2}})
    text = _refused(
        {"watchdog": {"heartbeat_timeout_s": 1.4}},
        "watchdog.heartbeat_timeout_s",
        "limits.max_blind_travel_m",
    )
    assert "travel 2.02 m" in text  # 1.4 m + 0.625 m stopping
    slow = {"max_linear_mps": 0.5, "max_reverse_mps": 0.3, "max_track_speed_mps": 0.5}
    slow_on = {**slow, "max_reverse_mps": 0.3}
    assert config_from_dict(
        {
            "limits": {"drum_off": slow, "drum_on": slow_on},
            "watchdog": {"heartbeat_timeout_s": 3.0},
        }
    )
    _refused({"limits": {"max_blind_travel_m": 1.0}}, "limits.max_blind_travel_m")


@pytest.mark.hazard("H17")
def test_the_guard_timeouts_are_bounded_while_the_guard_is_on():
    _refused({"guard": {"enabled": True, "timeout_s": 200.0}}, "guard.timeout_s")
    _refused({"guard": {"enabled": True, "frame_timeout_s": 200.0}}, "guard.frame_timeout_s")
    assert config_from_dict({"guard": {"timeout_s": 200.0}})  # unused while off


@pytest.mark.hazard("H17")
def test_a_supervised_speed_plus_its_band_must_fit_its_signal():
    """A drum runaway beyond max + band must be measurable: DrumSpeed saturates at
    its DBC maximum (read from the DBC), so 4.9 + 1.0 rev/s is refused."""
    _, drum_max = signal_range("MCU_Status", "DrumSpeed")
    _refused(
        {"limits": {"max_drum_speed_rps": 4.9}, "supervision": {"drum_band_rps": 1.0}},
        "supervision.drum_band_rps",
        "MCU_Status.DrumSpeed",
    )
    assert config_from_dict(
        {"limits": {"max_drum_speed_rps": drum_max - 1.1}, "supervision": {"drum_band_rps": 1.0}}
    )
    _, track_max = signal_range("MCU_Status", "RightTrackSpeed")
    limit = TurnerConfig().limits.drum_off.max_track_speed_mps
    _refused(  # at the saturation itself a runaway is not seen either
        {"supervision": {"track_band_mps": track_max - limit}},
        "supervision.track_band_mps",
        "MCU_Status.",
    )


@pytest.mark.hazard("H17")
def test_auto_without_the_protective_field_is_warned_about():
    assert GUARD_KEY in startup_warnings(TurnerConfig())
    assert GUARD_KEY not in startup_warnings(config_from_dict({"guard": {"enabled": True}}))
    off = config_from_dict({"operator": {"require_panel_confirmation": False}})
    assert PANEL_CONFIRMATION_KEY in startup_warnings(off)
    assert PANEL_CONFIRMATION_KEY not in startup_warnings(TurnerConfig())
    assert set(CONFIG_WARNING_FLAGS) == {GUARD_KEY, PANEL_CONFIRMATION_KEY}
    keys = {key for key, _, _ in iter_keys()}
    assert set(CONFIG_WARNING_FLAGS) <= keys  # the Status flags name real keys


def test_the_new_keys_are_documented():
    text = defaults_toml()
    assert "max_blind_travel_m = 2.0  #" in text
    assert "require_panel_confirmation = true  #" in text
    assert load_config(None) == TurnerConfig()


@pytest.mark.hazard("H17")
def test_every_implausible_key_is_named_at_once():
    """One start names every bad key (the site fixes them in one edit)."""
    _refused(
        {
            "watchdog": {"heartbeat_timeout_s": 200.0},
            "limits": {"max_drum_speed_rps": 4.9},
        },
        "watchdog.heartbeat_timeout_s",
        "supervision.drum_band_rps",
    )
