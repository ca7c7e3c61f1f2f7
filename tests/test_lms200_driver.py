"""The LMS200 driver against the emulator over a real pseudo-terminal with a real serial.Serial (no mocks)."""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import serial

from vecloc.errors import DeviceError
from vecloc.lms200 import protocol as P
from vecloc.lms200.driver import LMS200, DriverParams
from vecloc.lms200.emulator import EmulatorTiming, LMS200Emulator, SceneSource
from vecloc.scan import FLAG_DAZZLE, FLAG_NO_RETURN, FLAG_OK

pytestmark = pytest.mark.timeout(60)

FAST = dict(
    probe_timeout_s=0.15,
    request_timeout_s=0.5,
    mode_timeout_s=0.5,
    config_timeout_s=1.0,
    scan_timeout_s=0.5,
    reconnect_min_s=0.05,
    reconnect_max_s=0.3,
    give_up_s=15.0,
)


def _params(**kw) -> DriverParams:
    return DriverParams(**{**FAST, **kw})


@pytest.fixture
def emu(tmp_path: Path) -> Iterator[LMS200Emulator]:
    e = LMS200Emulator(
        SceneSource(speed_mps=0.0),  # the sensor stands at (1.5, 2) m facing down the room
        link=tmp_path / "ttyLMS",
        units_mm=False,  # the driver must switch the device to mm
        realtime_indices=True,  # telegram counters tell exactly which telegrams were lost
        dazzle_beams=(100, 101),
        timing=EmulatorTiming(power_on_s=0.2),
    )
    with e:
        yield e


def _take(it: Iterator, n: int) -> list:
    return list(itertools.islice(it, n))


def test_setup_handshake_switches_rate_units_and_streams(emu: LMS200Emulator) -> None:
    assert emu.baud == 9600 and not emu.config.units_mm
    with LMS200(emu.device_path, _params()) as drv:
        drv.connect()
        assert drv.type_string.startswith("LMS200;")
        assert drv.baud == 500000 and emu.baud == 500000
        assert emu.mode == P.MODE_CONTINUOUS and emu.variant == (180, 50)
        assert emu.config.units_mm and drv.config is not None and drv.config.units_mm
        assert drv.stats.config_writes == 1 and emu.stats.config_writes == 1
        scans = _take(drv.scans(), 20)
        assert emu.stats.acks == emu.stats.requests and emu.stats.naks == 0
    assert len(scans) == 20
    s = scans[-1]
    assert s.n_beams == 361 and s.max_range_m == pytest.approx(8.183)
    assert s.angles_rad[0] == pytest.approx(-np.pi / 2) and s.angles_rad[-1] == pytest.approx(np.pi / 2)
    # the scene: walls 2 m to either side; down the 10 m room beyond 8.183 m -> no return
    assert s.ranges_m[0] == pytest.approx(2.0, abs=0.002) and s.ranges_m[-1] == pytest.approx(2.0, abs=0.002)
    assert s.flags[180] == FLAG_NO_RETURN and np.isnan(s.ranges_m[180])
    assert s.flags[100] == FLAG_DAZZLE and s.flags[101] == FLAG_DAZZLE
    assert np.all(np.isfinite(s.ranges_m[s.flags == FLAG_OK]))
    assert drv.stats.lost_telegrams == 0 and drv.stats.crc_errors == 0
    assert all(b.t > a.t for a, b in itertools.pairwise(scans))
    # a second connection finds the device at 500 kBd, streaming, and writes no configuration
    with LMS200(emu.device_path, _params()) as again:
        again.connect()
        assert again.stats.config_writes == 0 and emu.stats.config_writes == 1
        assert len(_take(again.scans(), 3)) == 3


def test_variant_100_deg_1_deg(emu: LMS200Emulator) -> None:
    with LMS200(emu.device_path, _params(fov_deg=100, resolution_deg=1.0)) as drv:
        s = _take(drv.scans(), 3)[-1]
    assert emu.variant == (100, 100)
    assert s.n_beams == 101
    assert np.rad2deg(s.angles_rad[[0, -1]]) == pytest.approx([-50.0, 50.0])


def test_low_rate_device_skips_scans(emu: LMS200Emulator) -> None:
    with LMS200(emu.device_path, _params(baud=38400)) as drv:
        scans = _take(drv.scans(), 3)
        assert drv.baud == 38400
    assert len(scans) == 3
    # 732 bytes take 0.19 s at 38400 Bd: the device drops the scans measured meanwhile (TL Table 10-17)
    assert emu.stats.scans_skipped >= 2 * 6
    assert drv.stats.lost_telegrams == 0  # skipped scans are never sent, so no telegram is missing


def test_crc_faults_are_skipped_and_counted(emu: LMS200Emulator) -> None:
    with LMS200(emu.device_path, _params()) as drv:
        it = drv.scans()
        _take(it, 3)
        emu.corrupt_next(5)
        scans = _take(it, 25)
        assert drv.stats.crc_errors >= 5
        assert drv.stats.lost_telegrams == 5  # exactly the five bad telegrams
        assert drv.stats.timeouts == 0 and drv.stats.recoveries == 0
    assert all(s.ranges_m[0] == pytest.approx(2.0, abs=0.002) for s in scans)


def test_fake_header_and_garbage_do_not_swallow_real_frames(emu: LMS200Emulator) -> None:
    with LMS200(emu.device_path, _params()) as drv:
        it = drv.scans()
        before = _take(it, 3)
        emu.fake_header_next(1)  # a bad frame whose range data holds "02 80 D6 02"
        scans = before[-1:] + _take(it, 6)
        assert emu.stats.fake_headers_sent == 1
        assert drv.stats.lost_telegrams == 1  # only the bad frame itself
        emu.garbage_next(3, size=64)  # junk starting with a fake header before three frames
        scans += _take(it, 6)
        assert emu.stats.garbage_sent == 3
        assert drv.stats.lost_telegrams == 1  # the frames after the junk all arrive
        assert drv.stats.junk_bytes >= 3 * 64 and drv.stats.crc_errors >= 2
    idx = [s.meta["telegram_index"] for s in scans]
    assert sum((b - a) % 256 - 1 for a, b in itertools.pairwise(idx)) == 1  # one telegram missing in all


def test_nak_is_retried(emu: LMS200Emulator) -> None:
    emu.nak_next(2)
    with LMS200(emu.device_path, _params()) as drv:
        drv.connect()
        assert drv.stats.naks == 2 and emu.stats.naks == 2
        assert len(_take(drv.scans(), 2)) == 2


def test_silence_is_a_timeout_then_recovery(emu: LMS200Emulator) -> None:
    with LMS200(emu.device_path, _params()) as drv:
        it = drv.scans()
        _take(it, 3)
        emu.go_silent(0.8)
        scans = _take(it, 10)
        assert drv.stats.timeouts >= 1 and drv.stats.recoveries >= 1
        assert emu.mode == P.MODE_CONTINUOUS and emu.baud == 500000
    assert len(scans) == 10


def test_power_cycle_falls_back_to_9600_and_resumes(emu: LMS200Emulator) -> None:
    with LMS200(emu.device_path, _params()) as drv:
        it = drv.scans()
        _take(it, 3)
        assert emu.stats.baud_switches == 1
        emu.power_cycle(0.1)
        scans = _take(it, 10)
        assert emu.stats.power_cycles == 1
        # the device came back at 9600 Bd in polled mode; the driver found it there and set it up again
        assert emu.stats.baud_switches == 2 and emu.baud == 500000 and emu.mode == P.MODE_CONTINUOUS
        assert drv.stats.recoveries >= 1 and drv.stats.timeouts >= 1
    assert len(scans) == 10 and scans[-1].n_beams == 361


def test_unplugged_adapter_reconnects(emu: LMS200Emulator) -> None:
    with LMS200(emu.device_path, _params()) as drv:
        it = drv.scans()
        _take(it, 3)
        emu.unplug(0.5)
        scans = _take(it, 10)
        assert emu.stats.unplugs == 1
        assert drv.stats.port_errors >= 1 and drv.stats.reopens >= 1
    assert len(scans) == 10


def test_no_device_is_a_clear_error() -> None:
    master, slave = os.openpty()
    try:
        drv = LMS200(os.ttyname(slave), _params())
        with pytest.raises(DeviceError, match="no LMS200 answers"):
            drv.connect()
        drv.close()
    finally:
        os.close(master)
        os.close(slave)
    with pytest.raises(DeviceError, match=r"cannot|No such file|could not open"):
        LMS200("/nonexistent/ttyLMS", _params()).connect()


def test_wrong_password_is_reported(emu: LMS200Emulator) -> None:
    with LMS200(emu.device_path, _params(password=b"WRONG___")) as drv, pytest.raises(DeviceError, match="password"):
        drv.connect()


def test_emulator_answers_bad_crc_with_nak_only(emu: LMS200Emulator) -> None:
    with serial.Serial(emu.device_path, 9600, timeout=0.3) as ser:
        req = bytearray(P.build_request(P.CMD_TYPE))
        req[-1] ^= 1
        ser.write(bytes(req))
        assert ser.read(10) == b"\x15"
        ser.write(P.build_request(P.CMD_TYPE, address=0x05))  # another device: silence
        assert ser.read(10) == b""
        ser.write(P.build_request(P.CMD_TYPE))
        assert ser.read(1) == b"\x06"
        head = ser.read(4)
        tel = P.parse_telegram(head + ser.read((head[2] | head[3] << 8) + 2))
        assert P.parse_type_reply(tel).startswith("LMS200;")
        ser.baudrate = 38400  # the device is at 9600: it cannot read this
        ser.write(P.build_request(P.CMD_TYPE))
        assert ser.read(10) == b""
        assert emu.stats.garbled_in_bytes > 0


def test_driver_params_are_validated() -> None:
    with pytest.raises(DeviceError, match="baud"):
        DriverParams(baud=115200)
    with pytest.raises(DeviceError, match="variant"):
        DriverParams(fov_deg=180, resolution_deg=0.25)
    with pytest.raises(DeviceError, match="positive"):
        DriverParams(scan_timeout_s=0)
