"""WitMotion inclinometer: packet bytes as the datasheet gives them, and the real driver reading
the simulated sensor on a pty (resynchronising past corrupt packets)."""

import numpy as np
import pytest

from rig.core.errors import ChecksumError, RigError
from rig.core.geometry import rot_rpy_deg
from rig.devices.imu.sim_witmotion import SimWitMotion
from rig.devices.imu.witmotion import ANGLE, WitMotionInclinometer, angle_packet, decode_packet
from rig.devices.transport import SerialTransport


def test_angle_packet_bytes():
    # roll 90 deg = 16384 = 0x4000, pitch -45 deg = -8192 = 0xE000, yaw 0, version 0x0102
    packet = angle_packet(90.0, -45.0, 0.0, version=0x0102)
    assert packet[:10] == bytes([0x55, 0x53, 0x00, 0x40, 0x00, 0xE0, 0x00, 0x00, 0x02, 0x01])
    assert packet[10] == (0x55 + 0x53 + 0x40 + 0xE0 + 0x02 + 0x01) & 0xFF
    assert decode_packet(packet) == (ANGLE, (16384, -8192, 0, 0x0102))
    bad = bytearray(packet)
    bad[4] ^= 1
    with pytest.raises(ChecksumError, match="checksum"):
        decode_packet(bytes(bad))


def test_driver_reads_the_simulated_sensor_and_skips_corrupt_packets():
    R = rot_rpy_deg(4.0, -7.5, 30.0)
    sensor = SimWitMotion(lambda: R, np.random.default_rng(0), noise_deg=0.0, period_s=0.01)
    sensor.start()
    try:
        driver = WitMotionInclinometer(SerialTransport(sensor.port_name, 9600), timeout_s=2.0)
        driver.open()
        try:
            roll, pitch, yaw = driver.read_angles_deg()
            assert (roll, pitch, yaw) == pytest.approx((4.0, -7.5, 30.0), abs=180 / 32768)
            sensor.sim_corrupt_next = 20  # more than the driver discards before it reads
            np.testing.assert_allclose(np.degrees(driver.read_tilt_rad()), [4.0, -7.5], atol=180 / 32768)
            assert driver.bad_packets >= 1
        finally:
            driver.close()
    finally:
        sensor.close()


def test_simulated_sensor_states_its_lifecycle_errors():
    sensor = SimWitMotion(lambda: np.eye(3), np.random.default_rng(0), period_s=0.01)
    with pytest.raises(RigError, match="only available after start"):
        _ = sensor.port_name
    sensor.start()
    try:
        assert sensor.port_name.startswith("/dev/pts/")
        with pytest.raises(RigError, match="already started"):
            sensor.start()
    finally:
        sensor.close()
