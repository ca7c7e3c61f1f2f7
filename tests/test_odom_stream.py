"""Live odometry: the line format, UDP and serial streams, interpolation, constant-velocity prediction."""

from __future__ import annotations

import math
import os
import socket
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from vecloc.errors import DeviceError
from vecloc.odom_stream import (
    ConstantVelocityPredictor,
    LiveOdometry,
    OdometryBuffer,
    OdomLineError,
    SerialOdometry,
    UdpOdometry,
    format_odom_line,
    parse_odom_line,
    predict_constant_velocity,
)
from vecloc.scan import OdomRecord

pytestmark = pytest.mark.timeout(30)


def _wait(cond, timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def test_line_format() -> None:
    assert parse_odom_line("ODOM 1.5 -2 0.25 100.5", t_received=7.0) == OdomRecord(100.5, 1.5, -2.0, 0.25)
    assert parse_odom_line(b"ODOM 1 2 3\r\n", t_received=7.0) == OdomRecord(7.0, 1.0, 2.0, 3.0)
    carmen = "ODOM 1.0 2.0 0.5 0.1 0.0 0.0 1234.5 host 1234.6"
    assert parse_odom_line(carmen, t_received=0.0) == OdomRecord(1234.5, 1.0, 2.0, 0.5)
    assert parse_odom_line("   ", t_received=0.0) is None
    assert parse_odom_line("# a comment", t_received=0.0) is None
    rec = OdomRecord(12.25, 0.5, -0.75, 1.0)
    assert parse_odom_line(format_odom_line(rec), t_received=0.0) == rec
    for bad in ("POSE 1 2 3", "ODOM 1 2", "ODOM 1 2 3 4 5", "ODOM 1 x 3", "ODOM 1 2 nan", "ODOM " + "1 " * 200):
        with pytest.raises(OdomLineError):
            parse_odom_line(bad, t_received=0.0)


@given(st.binary(max_size=300))
def test_line_parser_never_raises_anything_else(raw: bytes) -> None:
    try:
        rec = parse_odom_line(raw, t_received=1.0)
    except OdomLineError:
        return
    assert rec is None or all(math.isfinite(v) for v in (rec.t, rec.x, rec.y, rec.theta))


def test_udp_stream_counts_bad_lines() -> None:
    with UdpOdometry(0) as odo, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        tx.sendto(b"ODOM 0 0 0 10.0\nODOM 1 0 0 11.0\n", ("127.0.0.1", odo.port))
        tx.sendto(b"garbage\n", ("127.0.0.1", odo.port))
        tx.sendto(b"ODOM 2 0 0 12.0", ("127.0.0.1", odo.port))
        assert _wait(lambda: len(odo.buffer) == 3 and odo.stats.skipped == 1)
        assert odo.buffer.pose_at(10.5, max_gap_s=2.0) == pytest.approx((0.5, 0.0, 0.0))
        assert [r.x for r in odo.buffer.drain()] == [0.0, 1.0, 2.0] and odo.buffer.drain() == []
    assert odo.stats.odometry == 3


def test_udp_binds_loopback_only() -> None:
    with pytest.raises(DeviceError, match="loopback"):
        UdpOdometry(0, host="0.0.0.0")


def test_serial_stream_over_a_pty() -> None:
    master, slave = os.openpty()
    try:
        import tty

        tty.setraw(slave)
        with SerialOdometry(os.ttyname(slave), baud=115200, clock=lambda: 99.0) as odo:
            os.write(master, b"ODOM 1 2 0.5\nODOM 1.5 2")
            os.write(master, b" 0.5 101.0\nbad line\n")
            assert _wait(lambda: len(odo.buffer) == 2 and odo.stats.skipped == 1)
            assert odo.buffer.latest() == OdomRecord(101.0, 1.5, 2.0, 0.5)
            assert odo.buffer.drain()[0] == OdomRecord(99.0, 1.0, 2.0, 0.5)  # stamped on arrival
    finally:
        os.close(master)
        os.close(slave)


def test_buffer_interpolates_and_refuses_gaps() -> None:
    b = OdometryBuffer()
    b.add(OdomRecord(0.0, 0.0, 0.0, math.pi - 0.1))
    b.add(OdomRecord(1.0, 1.0, 2.0, -math.pi + 0.1))
    x, y, th = b.pose_at(0.5, max_gap_s=2.0)
    assert (x, y) == pytest.approx((0.5, 1.0)) and math.cos(th) == pytest.approx(-1.0)  # through +-pi
    assert b.pose_at(0.5) is None  # the readings around it are more than 0.5 s apart
    assert b.pose_at(-0.1) is None
    assert b.pose_at(1.2) == pytest.approx((1.0, 2.0, -math.pi + 0.1))
    assert b.pose_at(3.0) is None  # too long after the last reading


@given(
    v=st.floats(-2.0, 2.0),
    w=st.floats(-1.5, 1.5),
    th0=st.floats(-math.pi, math.pi),
    dt=st.floats(0.01, 0.2),
    h=st.floats(0.0, 0.5),
)
def test_constant_velocity_predicts_an_arc_exactly(v: float, w: float, th0: float, dt: float, h: float) -> None:
    def pose(t: float):  # unicycle on an arc from (1, 2, th0)
        if abs(w) < 1e-12:
            return (1.0 + v * t * math.cos(th0), 2.0 + v * t * math.sin(th0), th0)
        # sin(a + b) - sin(a) = 2 cos(a + b/2) sin(b/2) (and the same for cos): no cancellation at tiny w
        chord = 2.0 * v / w * math.sin(0.5 * w * t)
        return (
            1.0 + chord * math.cos(th0 + 0.5 * w * t),
            2.0 + chord * math.sin(th0 + 0.5 * w * t),
            th0 + w * t,
        )

    got = predict_constant_velocity(0.0, pose(0.0), dt, pose(dt), dt + h, max_horizon_s=1.0)
    want = pose(dt + h)
    assert got[:2] == pytest.approx(want[:2], abs=1e-7)
    assert math.cos(got[2] - want[2]) == pytest.approx(1.0, abs=1e-9)


def test_predictor_holds_beyond_its_horizon_and_live_odometry_uses_it() -> None:
    p = ConstantVelocityPredictor(max_horizon_s=0.5)
    assert p.predict(0.0) is None
    p.update(0.0, (0.0, 0.0, 0.0))
    assert p.predict(1.0) == (0.0, 0.0, 0.0)
    p.update(1.0, (1.0, 0.0, 0.0))
    assert p.predict(1.5) == pytest.approx((1.5, 0.0, 0.0))
    assert p.predict(9.0) == pytest.approx((1.5, 0.0, 0.0))  # held after 0.5 s
    live = LiveOdometry()
    live.observe(0.0, (0.0, 0.0, 0.0))
    live.observe(0.1, (0.03, 0.0, 0.0))  # 0.3 m/s, the paper's simulated speed
    assert live.pose_for(0.2) == pytest.approx((0.06, 0.0, 0.0))
    with pytest.raises(DeviceError):
        ConstantVelocityPredictor(max_horizon_s=0.0)
