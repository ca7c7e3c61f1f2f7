"""``vecloc bench fuzz``: hypothesis throws damaged and hostile files at every reader (issue 13).

Readers: CARMEN logs (:class:`vecloc.io.carmen.CarmenReader`), ROS1 bags
(:class:`vecloc.io.rosbag.RosbagReader`), DXF plans (:func:`vecloc.dxf.read_dxf`, with the default
clean-up), JSON maps (:func:`vecloc.vmap.load_map`) and raw LMS200 captures
(:class:`vecloc.io.lms200_capture.Lms200CaptureReader`). Each case is a valid seed file of the
format mutated by hypothesis (bytes flipped, cut, deleted, duplicated; tokens of the format and
absurd numbers inserted; for JSON also documents built field by field), or random bytes. A case
passes when the reader reads it or refuses it with a :class:`~vecloc.errors.VeclocError` (one
line for the user); anything else is a crash, printed with its input saved under ``--out``.

    vecloc bench fuzz                      # 10,000 cases per reader
    vecloc bench fuzz --cases 500 --readers carmen json --out fuzz-crashes

Not run in CI (minutes of CPU); tests/test_fuzz_parsers.py keeps a small fuzz in the suite.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vecloc.errors import VeclocError

__all__ = ["READERS", "FuzzResult", "fuzz_reader", "main"]


# -- seeds: one small valid file per format --------------------------------------------------------------
def _carmen_seed() -> bytes:
    from vecloc.io.carmen import format_odom, format_scan
    from vecloc.scan import OdomRecord, Scan

    lines = ["# vecloc CARMEN log"]
    angles = np.linspace(-math.pi / 2, math.pi / 2, 31)
    for k in range(4):
        t = 1.0 + 0.1 * k
        ranges = 2.0 + 0.1 * np.arange(31) % 3
        lines.append(format_odom(OdomRecord(t, 0.1 * k, 0.0, 0.01 * k)))
        lines.append(format_scan(Scan(t, angles, ranges, max_range_m=8.0, odom_pose=(0.1 * k, 0.0, 0.01 * k))))
    lines.append(
        format_scan(
            Scan(2.0, angles, np.full(31, 3.0), max_range_m=8.0, odom_pose=(1, 0, 0), sensor_offset=(0.1, 0, 0))
        )
    )
    lines.append(format_scan(Scan(2.1, angles, np.full(31, 3.0), max_range_m=8.0)))
    return ("\n".join(lines) + "\n").encode()


def _json_seed() -> bytes:
    doc = {
        "format": "vecloc-map",
        "version": 1,
        "units": "m",
        "layers": ["WALLS", "DOORS"],
        "vectors": [[0, 0, 4, 0, 0], [4, 0, 4, 3, 0], [4, 3, 0, 3, 1], [0, 3, 0, 0, 0], [1, 1, 2, 1]],
        "meta": {"source": "fuzz"},
    }
    return json.dumps(doc).encode()


def _dxf_seed() -> bytes:
    import ezdxf

    doc = ezdxf.new("R2010", setup=False)
    doc.units = 6
    doc.layers.add("WALLS")
    msp = doc.modelspace()
    for a, b in [((0, 0), (6, 0)), ((6, 0), (6, 4)), ((6, 4), (0, 4)), ((0, 4), (0, 0))]:
        msp.add_line(a, b, dxfattribs={"layer": "WALLS"})
    msp.add_lwpolyline([(2, 1), (3, 1), (3, 2), (2, 2)], close=True, dxfattribs={"layer": "WALLS"})
    msp.add_arc((4.5, 2.0), 0.5, 0, 180, dxfattribs={"layer": "WALLS"})
    msp.add_circle((1.0, 3.0), 0.3)
    blk = doc.blocks.new("DESK")
    blk.add_line((0, 0), (1, 0))
    blk.add_line((1, 0), (1, 0.5))
    msp.add_blockref("DESK", (4, 0.5), dxfattribs={"rotation": 30})
    stream = __import__("io").StringIO()
    doc.write(stream)
    return stream.getvalue().encode()


def _lms200_seed() -> bytes:
    from vecloc.lms200 import protocol as P

    out = P.build_reply(0xA0, b"\x00")
    for k in range(3):
        r = np.full(181, 2.0 + 0.5 * k)
        r[10] = np.nan
        out += P.build_reply(P.REPLY_SCAN, P.encode_measurement(r, measuring_mode=0x00))
    return out


def _bag_seed(tf_static: bool = True) -> bytes:
    """A ROS1 bag: /tf_static (laser 0.2 m ahead of base_link), then three /scan and /odom messages."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)  # has no tf2_msgs: add it as a ROS1 bag defines it
    ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    T = ts.types
    with tempfile.TemporaryDirectory(prefix="vecloc-fuzz-") as tmp:
        path = Path(tmp) / "seed.bag"
        with Writer(path) as w:
            if tf_static:
                tf_c = w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts)
                stamp = T["builtin_interfaces/msg/Time"](sec=10, nanosec=0)
                tf = T["tf2_msgs/msg/TFMessage"](
                    transforms=[
                        T["geometry_msgs/msg/TransformStamped"](
                            header=T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="base_link"),
                            child_frame_id="laser",
                            transform=T["geometry_msgs/msg/Transform"](
                                translation=T["geometry_msgs/msg/Vector3"](x=0.2, y=0.0, z=0.3),
                                rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                            ),
                        )
                    ]
                )
                w.write(tf_c, int(10e9), ts.serialize_ros1(tf, "tf2_msgs/msg/TFMessage"))
            scan_c = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
            odom_c = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
            for k in range(3):
                t = 10.0 + 0.1 * k
                stamp = T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=round((t - int(t)) * 1e9))
                hdr = T["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id="laser")
                scan = T["sensor_msgs/msg/LaserScan"](
                    header=hdr,
                    angle_min=-math.pi / 2,
                    angle_max=math.pi / 2,
                    angle_increment=math.pi / 30,
                    time_increment=0.0,
                    scan_time=0.0,
                    range_min=0.1,
                    range_max=30.0,
                    ranges=np.linspace(1.0, 3.0, 31).astype(np.float32),
                    intensities=np.zeros(0, dtype=np.float32),
                )
                w.write(scan_c, int(t * 1e9), ts.serialize_ros1(scan, "sensor_msgs/msg/LaserScan"))
                V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
                cov = np.zeros(36)
                odom = T["nav_msgs/msg/Odometry"](
                    header=T["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id="odom"),
                    child_frame_id="base_link",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](
                        pose=T["geometry_msgs/msg/Pose"](
                            position=T["geometry_msgs/msg/Point"](x=0.1 * k, y=0.0, z=0.0),
                            orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
                        ),
                        covariance=cov,
                    ),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](
                        twist=T["geometry_msgs/msg/Twist"](
                            linear=V3(x=0.0, y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=0.0)
                        ),
                        covariance=cov,
                    ),
                )
                w.write(odom_c, int(t * 1e9), ts.serialize_ros1(odom, "nav_msgs/msg/Odometry"))
        return path.read_bytes()


# -- reading one case ---------------------------------------------------------------------------------------
def _read_carmen(path: Path) -> int:
    from vecloc.io.carmen import CarmenReader

    with CarmenReader(path) as r:
        return sum(1 for _ in r.records())


def _read_bag(path: Path) -> int:
    from vecloc.io.rosbag import RosbagReader

    with RosbagReader(path) as r:
        return sum(1 for _ in r.records())


def _read_dxf(path: Path) -> int:
    from vecloc.dxf import read_dxf

    return len(read_dxf(path))


def _read_json(path: Path) -> int:
    from vecloc.vmap import load_map

    vm = load_map(path)
    _ = vm.matching_view  # what localize builds next
    return len(vm)


def _read_lms200(path: Path) -> int:
    from vecloc.io.lms200_capture import Lms200CaptureReader

    with Lms200CaptureReader(path) as r:
        return sum(1 for _ in r.records())


@dataclass(frozen=True)
class _Reader:
    suffix: str
    seed: Callable[[], bytes]
    read: Callable[[Path], int]
    tokens: tuple[bytes, ...]


_NUMBERS = (b"nan", b"inf", b"-inf", b"1e300", b"-1e300", b"1e400", b"-0", b"0", b"-1", b"99999999999999999999999")
READERS: dict[str, _Reader] = {
    "carmen": _Reader(
        ".clf",
        _carmen_seed,
        _read_carmen,
        (b"FLASER", b"ROBOTLASER1", b"RAWLASER1", b"ODOM", b"\n", b" ", b"#", b"\x00", b"\xff\xfe", *_NUMBERS),
    ),
    "bag": _Reader(".bag", _bag_seed, _read_bag, (b"\x00" * 4, b"\xff" * 4, b"op=\x02", b"op=\x05", b"#ROSBAG V2.0\n")),
    "dxf": _Reader(
        ".dxf",
        _dxf_seed,
        _read_dxf,
        (b"  0\nLINE\n", b"  0\nEOF\n", b"  0\nENDSEC\n", b"  0\nSECTION\n", b"  8\n", b" 10\n", b"\n", *_NUMBERS),
    ),
    "json": _Reader(
        ".json",
        _json_seed,
        _read_json,
        (b"[", b"]", b"{", b"}", b",", b'"', b"null", b"true", b'"layers"', b'"units": "mm"', b"[[", *_NUMBERS),
    ),
    "lms200": _Reader(".bin", _lms200_seed, _read_lms200, (b"\x02\x80", b"\x02\x81", b"\xb0", b"\x06", b"\x15")),
}


# -- hypothesis strategies ------------------------------------------------------------------------------------
def _mutated(seed: bytes, tokens: tuple[bytes, ...], *, light: bool = False):
    """``seed`` with 1-12 edits (``light``: 1-3 bytes changed in place, so most cases still parse)."""
    from hypothesis import strategies as st

    pos = st.integers(0, 2**31)
    flip = st.tuples(st.just("flip"), pos, st.integers(0, 255))
    if light:
        op = flip
    else:
        op = st.one_of(
            flip,
            st.tuples(st.just("cut"), pos, st.just(0)),
            st.tuples(st.just("delete"), pos, st.integers(1, 256)),
            st.tuples(st.just("dup"), pos, st.integers(1, 512)),
            st.tuples(st.just("insert"), pos, st.sampled_from(tokens)),
            st.tuples(st.just("insert"), pos, st.binary(min_size=1, max_size=24)),
        )

    def apply(ops) -> bytes:
        data = bytearray(seed)
        for kind, p, arg in ops:
            k = p % (len(data) + 1)
            if kind == "flip" and data:
                data[k % len(data)] = arg
            elif kind == "cut":
                del data[k:]
            elif kind == "delete":
                del data[k : k + arg]
            elif kind == "dup":
                data[k:k] = data[k : k + arg]
            elif kind == "insert":
                data[k:k] = arg
        return bytes(data)

    return st.lists(op, min_size=1, max_size=3 if light else 12).map(apply)


def _json_docs():
    """Documents built field by field: the right keys with any JSON values, and numbers at the edges."""
    from hypothesis import strategies as st

    num = st.one_of(
        st.integers(-(10**6), 10**6),
        st.integers(-(10**500), 10**500),
        st.floats(allow_nan=False, allow_infinity=False),
        st.sampled_from([0.0, 1e-300, 1e300, 2**31, 2**63]),
    )
    scalar = st.one_of(st.none(), st.booleans(), num, st.text(max_size=8))
    any_json = st.recursive(
        scalar,
        lambda c: st.one_of(st.lists(c, max_size=4), st.dictionaries(st.text(max_size=6), c, max_size=4)),
        max_leaves=12,
    )
    row = st.one_of(st.lists(num, min_size=4, max_size=5), st.lists(scalar, max_size=6), any_json)
    doc = st.fixed_dictionaries(
        {"format": st.one_of(st.just("vecloc-map"), scalar)},
        optional={
            "version": st.one_of(st.just(1), any_json),
            "units": st.one_of(st.sampled_from(["m", "mm", "cm", "in", "ft", "furlong", ""]), any_json),
            "layers": st.one_of(st.lists(st.text(max_size=6), max_size=4), any_json),
            "vectors": st.one_of(st.lists(row, max_size=30), any_json),
            "meta": any_json,
        },
    )
    return doc.map(lambda d: json.dumps(d, allow_nan=True).encode())


def _json_edits():
    """The seed document with a few of its parts replaced by other JSON values (mostly still JSON maps)."""
    from hypothesis import strategies as st

    base = json.loads(_json_seed())
    num = st.one_of(st.integers(-(10**400), 10**400), st.floats(), st.sampled_from([0, -1, 2**31, 1e300]))
    value = st.recursive(
        st.one_of(st.none(), st.booleans(), num, st.text(max_size=6)),
        lambda c: st.one_of(st.lists(c, max_size=5), st.dictionaries(st.text(max_size=5), c, max_size=3)),
        max_leaves=10,
    )
    keys = st.sampled_from(["format", "version", "units", "layers", "vectors", "meta"])
    edit = st.one_of(
        st.tuples(st.just("set"), keys, value),
        st.tuples(st.just("del"), keys, st.none()),
        st.tuples(st.just("row"), st.integers(0, 10), st.lists(st.one_of(num, value), max_size=6)),
        st.tuples(st.just("num"), st.integers(0, 30), num),
    )

    def apply(edits) -> bytes:
        d = json.loads(json.dumps(base))
        for kind, key, v in edits:
            if kind == "set":
                d[key] = v
            elif kind == "del":
                d.pop(key, None)
            elif kind == "row" and isinstance(d.get("vectors"), list):
                rows = d["vectors"]
                rows[key % (len(rows) + 1) :] = [v, *rows[key % (len(rows) + 1) + 1 :]]
            elif kind == "num" and isinstance(d.get("vectors"), list) and d["vectors"]:
                row = d["vectors"][key % len(d["vectors"])]
                if isinstance(row, list) and row:
                    row[key % len(row)] = v
        return json.dumps(d, allow_nan=True).encode()

    return st.lists(edit, min_size=0, max_size=4).map(apply)


def _cases(name: str):
    from hypothesis import strategies as st

    r = READERS[name]
    seed = r.seed()
    parts = [_mutated(seed, r.tokens), _mutated(seed, r.tokens), _mutated(seed, r.tokens, light=True)]
    parts.append(st.binary(max_size=4096))
    if name == "json":
        parts += [_json_docs(), _json_edits(), _json_edits()]
    return st.one_of(*parts)


# -- running -------------------------------------------------------------------------------------------------
@dataclass
class FuzzResult:
    reader: str
    cases: int = 0
    read: int = 0  # read without an error
    refused: int = 0  # refused with a VeclocError
    multiline: list[dict] = field(default_factory=list)  # refused, but the message has several lines
    crashes: list[dict] = field(default_factory=list)
    slowest_ms: float = 0.0
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return {
            "reader": self.reader,
            "cases": self.cases,
            "read": self.read,
            "refused": self.refused,
            "crashes": len(self.crashes),
            "multiline_refusals": len(self.multiline),
            "slowest_ms": round(self.slowest_ms, 1),
            "seconds": round(self.seconds, 1),
            "first_crashes": self.crashes[:5],
            "first_multiline": self.multiline[:3],
        }


def fuzz_reader(name: str, n_cases: int, *, seed: int = 0, crash_dir: Path | None = None) -> FuzzResult:
    """Run ``n_cases`` hypothesis cases against one reader; crashes are counted, not raised."""
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import seed as hyp_seed

    reader = READERS[name]
    res = FuzzResult(name)
    strategy = _cases(name)
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=f"vecloc-fuzz-{name}-") as tmp:
        path = Path(tmp) / f"case{reader.suffix}"

        def one(data: bytes) -> None:
            path.write_bytes(data)
            t0 = time.perf_counter()
            try:
                reader.read(path)
                res.read += 1
            except VeclocError as err:
                res.refused += 1
                if "\n" in str(err).strip():  # the CLI prints a refusal as one line: this one would take more
                    res.multiline.append(_crash(f"{name}-multiline", data, err, crash_dir, len(res.multiline)))
            except RecursionError as err:
                res.crashes.append(_crash(name, data, err, crash_dir, len(res.crashes)))
            except Exception as err:  # the bug this bench is after
                res.crashes.append(_crash(name, data, err, crash_dir, len(res.crashes)))
            res.cases += 1
            res.slowest_ms = max(res.slowest_ms, 1e3 * (time.perf_counter() - t0))

        round_ = 0
        while res.cases < n_cases:  # hypothesis may stop a round early: run rounds until enough cases
            todo = n_cases - res.cases
            test = settings(
                max_examples=todo,
                deadline=None,
                database=None,
                phases=[Phase.generate],
                suppress_health_check=list(HealthCheck),
            )(given(strategy)(one))
            hyp_seed(seed * 1000 + round_)(test)()
            round_ += 1
    res.seconds = time.perf_counter() - t_start
    return res


def _crash(name: str, data: bytes, err: BaseException, crash_dir: Path | None, k: int) -> dict:
    where = traceback.extract_tb(err.__traceback__)[-1] if err.__traceback__ else None
    info = {
        "error": f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"[:300],
        "at": f"{where.filename}:{where.lineno}" if where else "",
        "bytes": len(data),
    }
    if crash_dir is not None and k < 20:
        crash_dir.mkdir(parents=True, exist_ok=True)
        p = crash_dir / f"{name}-{k:02d}{READERS[name.split('-')[0]].suffix}"
        p.write_bytes(data)
        info["input"] = str(p)
    return info


def main(args: argparse.Namespace) -> int:
    names = args.readers or list(READERS)
    unknown = [n for n in names if n not in READERS]
    if unknown:
        raise VeclocError(f"unknown reader(s) {', '.join(unknown)}; choose from {', '.join(READERS)}")
    if args.cases < 1:
        raise VeclocError(f"--cases must be at least 1, got {args.cases}")
    quiet = [logging.getLogger(n) for n in ("vecloc", "ezdxf", "rosbags", "app")]
    levels = [lg.level for lg in quiet]
    for lg in quiet:
        lg.setLevel(logging.CRITICAL)  # readers warn about every damaged record: thousands of lines
    rows = []
    try:
        for name in names:
            res = fuzz_reader(name, args.cases, seed=args.seed, crash_dir=args.out)
            rows.append(res.to_dict())
            print(
                f"{name:7s} {res.cases:7,d} cases: {res.read:7,d} read, {res.refused:7,d} refused (one line), "
                f"{len(res.crashes)} crashes; slowest {res.slowest_ms:7.1f} ms; {res.seconds:6.1f} s",
                flush=True,
            )
            for c in res.crashes[:5]:
                print(f"    crash: {c['error']} at {c['at']}" + (f" ({c['input']})" if "input" in c else ""))
            if res.multiline:
                c = res.multiline[0]
                print(f"    {len(res.multiline)} refusal(s) of several lines, first: {c['error']} at {c['at']}")
    finally:
        for lg, lv in zip(quiet, levels, strict=True):
            lg.setLevel(lv)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "fuzz.json").write_text(json.dumps(rows, indent=1) + "\n")
    total = sum(r["crashes"] for r in rows)
    print(f"total: {sum(r['cases'] for r in rows):,} cases, {total} crashes")
    return 1 if total else 0
