"""``SensorSuite.sample_period`` (one call per control period) gives exactly the frames of
``SensorSuite.sample`` called substep by substep: same ids, bytes, timestamps and noise draws."""

from __future__ import annotations

import numpy as np

from odin_fc.model import default_params
from odin_fc.protocol.can import decode
from sim_bridge.sensors import SensorConfig, SensorSuite

P = default_params()
H = 0.005


def suite(seed: int, config: SensorConfig) -> SensorSuite:
    return SensorSuite(P, config, H, np.random.default_rng(seed))


def name_of(frame) -> str:
    decoded = decode(frame)
    assert decoded is not None
    return decoded[0]


def frames_key(frames):
    return [(f.arbitration_id, bytes(f.data), f.timestamp) for f in frames]


def test_period_batches_equal_substep_by_substep_sampling():
    config = SensorConfig(gyro_bias=(0.01, -0.02, 0.0), pressure_bias=5.0)
    one, batch = suite(4, config), suite(4, config)
    rng = np.random.default_rng(0)
    x = np.zeros(12)
    a, b = [], []
    for k in range(600):  # long enough to refill the noise block (4096 draws) a few times
        states = x + np.cumsum(rng.normal(0.0, 0.01, (4, 12)), axis=0)
        states[:, 5] += 3.1  # near the yaw wrap
        prev = x
        for j in range(4):
            a += one.sample(4 * k + j + 1, states[j], prev)
            prev = states[j]
        b += batch.sample_period(4 * k + 1, states, x)
        x = states[-1]
    assert len(a) == len(b) > 2000
    assert frames_key(a) == frames_key(b)
    names = {name_of(f) for f in b}
    assert names == {"SENSOR_GYRO", "SENSOR_ACCEL", "SENSOR_ATTITUDE", "SENSOR_DEPTH"}


def test_batches_follow_the_configured_rates():
    batch = suite(1, SensorConfig(imu_rate=200.0, attitude_rate=40.0, depth_rate=10.0))
    frames = []
    x = np.zeros(12)
    for k in range(50):  # 1 s
        frames += batch.sample_period(4 * k + 1, np.zeros((4, 12)), x)
    counts: dict[str, int] = {}
    for f in frames:
        name = name_of(f)
        counts[name] = counts.get(name, 0) + 1
    assert counts == {"SENSOR_GYRO": 200, "SENSOR_ACCEL": 200, "SENSOR_ATTITUDE": 40, "SENSOR_DEPTH": 10}
