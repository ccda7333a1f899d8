"""Bus load of ODIN's frame set on classical CAN at 1 Mbit/s (docs/can-protocol.md, "Bus load")."""

from __future__ import annotations

import pytest

from odin_fc.driver.node_status import REPEAT_PERIOD
from odin_fc.protocol.can.busload import bus_load, frame_bits
from sim_bridge.esc import EscConfig
from sim_bridge.sensors import SensorConfig
from sim_bridge.simulator import SimConfig


def default_rates(sitl: bool = False) -> dict[str, float]:
    """Frames per second of each DBC message at the default rates (the simulator's, the FC's)."""
    control = 1.0 / SimConfig().period  # the FC sends one command frame per thruster per tick
    sensors, esc = SensorConfig(), EscConfig()
    rates = {f"THRUSTER_CMD_{i}": control for i in range(1, 9)}
    rates |= {f"THRUSTER_STATUS_{i}": esc.status_rate for i in range(1, 9)}
    rates |= {"SENSOR_DEPTH": sensors.depth_rate, "SENSOR_GYRO": sensors.imu_rate,
              "SENSOR_ACCEL": sensors.imu_rate, "SENSOR_ATTITUDE": sensors.attitude_rate}
    rates["FC_STATUS"] = 1.0 / REPEAT_PERIOD  # the FC's node status: 1 Hz, plus one at each mode change
    if sitl:
        rates |= {"SITL_SYNC": control, "FC_SYNC": control}
    return rates


def test_frame_bits_of_classical_can():
    # 47 + 8n bits; worst-case stuffing adds floor((34 + 8n - 1) / 4)
    assert frame_bits(8) == 111 and frame_bits(8, worst_case_stuffing=True) == 135
    assert frame_bits(4) == 79 and frame_bits(4, worst_case_stuffing=True) == 95
    assert frame_bits(0) == 47
    with pytest.raises(ValueError, match=r"0\.\.8"):
        frame_bits(9)


def test_default_frame_set_uses_about_11_percent_of_1_mbit():
    rates = default_rates()
    # 8 commands and 8 status frames at 50 Hz (not 8 x 25), depth 25, gyro and accel 100, attitude 50
    assert sum(rates.values()) == pytest.approx(8 * 50 + 8 * 50 + 25 + 2 * 100 + 50 + 1) == 1076
    load = bus_load(rates)
    # 8-byte frames 111 bits, 4-byte ones (commands, FC_STATUS) 79: 106 604
    assert load.bits_per_s == pytest.approx((8 * 50 + 1) * 79 + (8 * 50 + 25 + 200 + 50) * 111)
    assert load.load == pytest.approx(0.1065, abs=5e-4)
    assert load.load_worst == pytest.approx(0.1291, abs=5e-4)
    sitl = bus_load(default_rates(sitl=True))  # plus SITL_SYNC (8 bytes) and FC_SYNC (4) per tick
    assert sitl.frames_per_s == 1176
    assert sitl.load == pytest.approx(0.1160, abs=5e-4)
