"""[drivers] configuration, units and building a backend from config."""

import math

import pytest
from endolock.drivers.base import counts_to_rad, driver_from_config, rad_to_counts
from endolock.hil.dxl_sim import DxlBusSim

from endolock.config import parse_config
from endolock.errors import ConfigError

pytestmark = pytest.mark.timeout(10)


def test_units_round_trip():
    assert rad_to_counts(math.pi, 4096) == 2048
    assert rad_to_counts(-2 * math.pi, 4096) == -4096
    assert counts_to_rad(1024, 4096) == pytest.approx(math.pi / 2)


def test_default_config_still_loads_and_backend_sections_parse():
    assert parse_config("").drivers.backend == "sim"
    cfg = parse_config("""
[drivers]
backend = "cia402"
[drivers.cia402]
interface = "virtual"
channel = "x"
node_ids = [5, 6, 7, 8]
mode = "pp"
""").drivers
    assert cfg.cia402.node_ids == (5, 6, 7, 8) and cfg.cia402.mode == "pp"


@pytest.mark.parametrize("text,match", [
    ('[drivers.dynamixel]\nbaud = 12345', r"drivers.dynamixel.baud = 12345: expected one of"),
    ('[drivers.dynamixel]\nids = [1, 1, 2, 3]', r"ids = \[1, 1, 2, 3\]: expected distinct"),
    ('[drivers.dynamixel]\nwatchdog_ms = 5000', r"watchdog_ms = 5000: expected a value"),
    ('[drivers.cia402]\nconsumer_ms = 10', r"consumer_ms = 10: expected more than heartbeat_ms"),
    ('[drivers.cia402]\nmaster_id = 2', r"master_id = 2 is also a drive"),
    ('[drivers]\nbackend = "dynamixel"\n[drivers.dynamixel]\nids = [1, 2]', r"2 IDs for n_motors = 4"),
    ('[drivers.cia402]\nbitrate = "fast"', r"bitrate = 'fast': expected a whole number"),
])
def test_bad_values_are_one_clear_line(text, match):
    with pytest.raises(ConfigError, match=match) as exc:
        parse_config(text)
    assert "\n" not in str(exc.value)


def test_driver_from_config_builds_the_named_backend_with_its_section():
    with DxlBusSim([1, 2, 3, 4]) as sim:
        cfg = parse_config(f'[drivers]\nbackend = "dynamixel"\n[drivers.dynamixel]\nport = "{sim.port}"\n').drivers
        with driver_from_config(cfg) as drv:
            assert drv.backend == "dynamixel" and drv.cfg.port == sim.port
            drv.enable()
            assert drv.read().ok


def test_each_backend_gets_its_own_section_from_the_deployment_file():
    import dataclasses

    cfg = parse_config('[drivers.dynamixel]\nids = [7, 8, 9, 10]\n[drivers.cia402]\nnode_ids = [3, 4, 5, 6]\n').drivers
    assert driver_from_config(dataclasses.replace(cfg, backend="dynamixel")).ids == (7, 8, 9, 10)
    assert driver_from_config(dataclasses.replace(cfg, backend="cia402")).ids == (3, 4, 5, 6)
