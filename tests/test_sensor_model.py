"""A scenario's sensors' world (sim/sensor_model.py) and the scenarios built on it:
realistic by default, ideal twins, strict tables, extends-variants, loop and sensors."""

from __future__ import annotations

import math

import pytest

from bench.scenario import ScenarioError, available, load_scenario, scenario_from_dict
from sensing.sensor_specs import ANTENNA_LEVER_M, rtk_rms_m
from sim import sensor_model
from sim.gnss_errors import GnssErrorParams
from sim.terrain import Flat, Terrain


def test_realistic_defaults_come_from_the_datasheets():
    m = sensor_model.from_table(None)
    assert m.model == "realistic"
    e = m.gnss_error_params()
    assert math.sqrt(2) * e.horizontal_sigma_m == pytest.approx(rtk_rms_m(2.0))
    assert e.short_m > 0 and e.long_m > 0 and e.rtk_loss_rate_per_s > 0
    assert isinstance(m.ground(), Terrain)
    assert m.antenna()[0] == ANTENNA_LEVER_M
    assert m.drum_slip() > 0
    far = sensor_model.from_table({"gnss": {"baseline_km": 10.0}}).gnss_error_params()
    assert math.sqrt(2) * far.horizontal_sigma_m == pytest.approx(0.018)  # 8 mm + 10 ppm km


def test_ideal_is_the_same_sigmas_as_white_noise_on_flat_ground():
    real = sensor_model.from_table({"model": "realistic"})
    ideal = sensor_model.from_table({"model": "ideal"})
    r, i = real.gnss_error_params(), ideal.gnss_error_params()
    assert i.horizontal_sigma_m == pytest.approx(r.horizontal_sigma_m)
    assert i.heading_sigma_rad == pytest.approx(r.heading_sigma_rad)
    assert (i.short_m, i.long_m, i.rtk_loss_rate_per_s, i.vibration_m) == (0, 0, 0, 0)
    assert i.reflectors == () and i.heading_dropout_rate_per_s == 0
    assert isinstance(ideal.ground(), Flat)
    assert ideal.drum_slip() == 0.0
    imu = ideal.imu_params()
    assert imu.accel_vibration_mps2 == 0 and imu.attitude_wander_rad == 0


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"model": "perfect"}, "sensors.model"),
        ({"colour": 1}, "sensors.colour: unknown key"),
        ({"gnss": {"whte_m": 0.1}}, "sensors.gnss.whte_m: unknown key"),
        ({"gnss": {"white_m": -1.0}}, "sensors.gnss: white_m"),
        ({"gnss": {"baseline_km": -3}}, "sensors.gnss.baseline_km"),
        ({"gnss": {"reflectors": [{"x0_m": 0, "y0_m": 0, "x1_m": 1}]}}, "reflectors[0]"),
        ({"terrain": {"slope_east": 0.8}}, "sensors.terrain: slope_east"),
        ({"imu": {"attitude_tau_s": 0}}, "sensors.imu"),
        ({"mounting": {"antenna_lever_m": [0, 1]}}, "sensors.mounting.antenna_lever_m"),
        ({"slip": {"drum_slip": 0.5}}, "sensors.slip.drum_slip"),
        ({"gnss": 3}, "sensors.gnss: expected a table"),
    ],
)
def test_bad_tables_are_refused_naming_the_key(table, key):
    with pytest.raises(ValueError, match=key.replace(".", r"\.").replace("[", r"\[")):
        sensor_model.from_table(table)
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.").replace("[", r"\[")):
        scenario_from_dict(
            {
                "name": "x",
                "duration_s": 10,
                "driver": "follower",
                "path": {"kind": "circle", "radius_m": 5, "speed_mps": 0.4},
                "sensors": table,
            }
        )


def test_table_round_trips_through_the_run_folder_file(tmp_path):
    import tomli_w

    sc = load_scenario("circle")
    f = tmp_path / "sensors.toml"
    f.write_text(tomli_w.dumps({"sensors": sc.sensors.as_table()}))
    back = sensor_model.load(f)
    assert back.gnss_error_params() == sc.sensors.gnss_error_params()
    assert back.antenna() == sc.sensors.antenna()
    assert len(back.gnss_error_params().reflectors) == 2


def test_closed_loop_scenarios_are_realistic_with_ideal_twins():
    """Every shipped closed-loop scenario runs on the realistic sensors and has an
    ``_ideal`` twin that differs only in its sensors; the open-loop replays say so."""
    names = set(available())
    closed = [n for n in names if load_scenario(n).loop == "closed"]
    assert {"circle", "lemniscate", "circle_gnss_outage", "circle_mpc", "lemniscate_mpc"} <= set(
        closed
    )
    for name in closed:
        sc = load_scenario(name)
        if name.endswith("_ideal"):
            assert sc.sensors.model == "ideal"
            twin = load_scenario(name.removesuffix("_ideal"))
            assert twin.sensors.model == "realistic"
            assert (twin.path, twin.controller, twin.events, twin.drum, twin.plant) == (
                sc.path,
                sc.controller,
                sc.events,
                sc.drum,
                sc.plant,
            )
            assert twin.sensors.seed == sc.sensors.seed
        else:
            assert sc.sensors.model == "realistic", name
            assert f"{name}_ideal" in names, name
    for name in ("circle_replay", "lemniscate_replay", "short", "maintenance", "nav_crash"):
        assert load_scenario(name).loop == "open"


def test_extends_merges_tables_and_a_loop_is_refused(tmp_path):
    (tmp_path / "base.toml").write_text(
        'name = "base"\nduration_s = 10\ndriver = "follower"\n'
        'path = {kind = "circle", radius_m = 5, speed_mps = 0.4}\n'
        "[sensors]\nseed = 4\n[sensors.gnss]\nbaseline_km = 5.0\n"
    )
    (tmp_path / "twin.toml").write_text(
        'extends = "base"\nname = "twin"\n[sensors]\nmodel = "ideal"\n'
    )
    twin = load_scenario(tmp_path / "twin.toml")
    assert twin.name == "twin" and twin.sensors.model == "ideal" and twin.sensors.seed == 4
    assert twin.sensors.gnss == {"baseline_km": 5.0}
    (tmp_path / "a.toml").write_text('extends = "b"\n')
    (tmp_path / "b.toml").write_text('extends = "a"\n')
    with pytest.raises(ScenarioError, match="extends"):
        load_scenario(tmp_path / "a.toml")


def test_gnss_error_defaults_are_datasheet_not_white():
    e = GnssErrorParams()
    assert e.white_m < e.horizontal_sigma_m  # most of the error is correlated
