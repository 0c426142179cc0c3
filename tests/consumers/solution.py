#!/usr/bin/env python3
"""Reads the INS navigation solution (`ins/v1/navigation/solution`) over iceoryx2 shared memory.

An example of another process on the vehicle subscribing to the INS directly, with iceoryx2's
Python package (`pip install iceoryx2==0.10.0`, the release of the Rust crate in Cargo.lock).
The payload is mirrored with ctypes (`NavSolution`, `Header`); the mirror must match the Rust
declaration in `messages/src/lib.rs` field for field. iceoryx2 checks the type name, size and
alignment; this script also requires the service's `ins.layout` attribute, the layout
fingerprint the Rust side computes from the field names, types and order
(`messages/src/layout.rs`), computed here from the mirror: a mirror that no longer matches is
refused instead of misread.

    python3 tests/consumers/solution.py --domain vehicle --out nav.csv

prints one line per solution (or writes them to --out) in the format of `solution.csv`, and
ends at the end of the stream (the sample flagged end-of-stream), on Ctrl-C, or after
--timeout seconds without a sample.
"""

import argparse
import ctypes
import math
import os
import sys
import time

import iceoryx2 as iox2

# ---- the payload, as in messages/src/lib.rs ----

NAV_STATE_WORDS = 64
HEADER_END_OF_STREAM = 1
MODES = ["idle", "coarse_leveling", "fine_leveling", "gyrocompassing", "navigate", "fault"]


class Header(ctypes.Structure):
    """`ins::Header/v1`: the header every sample carries."""

    _fields_ = [
        ("imu_seq", ctypes.c_uint64),
        ("sensor_time_ns", ctypes.c_int64),
        ("stream_seq", ctypes.c_uint64),
        ("origin_mono_ns", ctypes.c_uint64),
        ("publish_mono_ns", ctypes.c_uint64),
        ("stage", ctypes.c_uint16),
        ("reserved", ctypes.c_uint16),
        ("flags", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name():
        return "ins::Header/v1"


class NavSolution(ctypes.Structure):
    """`ins::NavSolution/v2`: the navigation solution (angles in rad, ENU, metres)."""

    _fields_ = [
        ("header", Header),
        ("lat", ctypes.c_double),
        ("lon", ctypes.c_double),
        ("height", ctypes.c_double),
        ("vel_enu", ctypes.c_double * 3),
        ("q_bn", ctypes.c_double * 4),
        ("euler", ctypes.c_double * 3),
        ("frame_rate", ctypes.c_double * 3),
        ("mode", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("state_len", ctypes.c_uint32),
        ("state_version", ctypes.c_uint32),
        ("state", (ctypes.c_double * 8) * 8),
        ("sigma_enu", ctypes.c_double * 3),
        ("sigma_heading", ctypes.c_double),
        ("aiding", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("coasting_s", ctypes.c_double),
    ]

    @staticmethod
    def type_name():
        # The pinned iceoryx2 type name of the Rust side (`#[type_name(...)]`).
        return "ins::NavSolution/v2"


# ---- the layout fingerprint of messages/src/layout.rs ----

FNV_OFFSET = 0xCBF29CE484222325
FNV_PRIME = 0x100000001B3
MASK = (1 << 64) - 1
PRIMITIVES = {
    ctypes.c_uint8: "u8",
    ctypes.c_uint16: "u16",
    ctypes.c_uint32: "u32",
    ctypes.c_uint64: "u64",
    ctypes.c_int8: "i8",
    ctypes.c_int16: "i16",
    ctypes.c_int32: "i32",
    ctypes.c_int64: "i64",
    ctypes.c_float: "f32",
    ctypes.c_double: "f64",
}


def fnv1a(text):
    h = FNV_OFFSET
    for b in text.encode():
        h = ((h ^ b) * FNV_PRIME) & MASK
    return h


def mix(acc, value):
    for b in value.to_bytes(8, "little"):
        acc = ((acc ^ b) * FNV_PRIME) & MASK
    return acc


def fingerprint(t):
    """The fingerprint of a ctypes type, as `Layout::FINGERPRINT` of its Rust twin."""
    if t in PRIMITIVES:
        return fnv1a(PRIMITIVES[t])
    if issubclass(t, ctypes.Array):
        return mix(mix(fnv1a("array"), fingerprint(t._type_)), t._length_)
    acc = fnv1a(t.type_name())
    for name, ft in t._fields_:
        acc = mix(acc, fnv1a(name))
        acc = mix(acc, fingerprint(ft))
    return mix(acc, ctypes.sizeof(t))


# ---- the row, as solution.csv writes it (services/supervisor/src/output.rs) ----

HEADER_LINE = "t,lat_deg,lon_deg,h_m,ve,vn,vu,roll_deg,pitch_deg,heading_deg,mode"


def row(n):
    heading = math.degrees(n.euler[2]) % 360.0
    if heading >= 360.0 - 5e-7:
        heading = 0.0
    mode = MODES[n.mode] if n.mode < len(MODES) else str(n.mode)
    return "%.6f,%.9f,%.9f,%.4f,%.4f,%.4f,%.4f,%.6f,%.6f,%.6f,%s" % (
        n.header.sensor_time_ns * 1e-9,
        math.degrees(n.lat),
        math.degrees(n.lon),
        n.height,
        n.vel_enu[0],
        n.vel_enu[1],
        n.vel_enu[2],
        math.degrees(n.euler[0]),
        math.degrees(n.euler[1]),
        heading,
        mode,
    )


# ---- the domain and the service, as the Rust runtime opens them ----


def domain_config(domain):
    """The iceoryx2 configuration of an INS domain (services/runtime/src/domain.rs)."""
    config = iox2.config.default()
    g = config.global_cfg
    g.prefix = iox2.FileName.new("ins_%s_" % domain)
    base = os.environ.get("INS_IOX2_ROOT", "/tmp/iceoryx2")
    g.root_path = iox2.Path.new(os.path.join(base, "ins_%s" % domain) + "/")
    # Only the supervisor removes dead nodes (IOX2-NOTES.md, pitfall 8).
    g.node.cleanup_dead_nodes_on_creation = False
    g.node.cleanup_dead_nodes_on_destruction = False
    g.service.cleanup_dead_nodes_on_open = False
    return config


def open_solution_service(node, deadline):
    """Opens `ins/v1/navigation/solution` with the limits of messages/src/topics.rs and the
    layout fingerprint required, waiting for the navigation stage to create it."""
    key = iox2.AttributeKey.new("ins.layout")
    value = iox2.AttributeValue.new("%016x" % fingerprint(NavSolution))
    verifier = iox2.AttributeVerifier.new().require(key, value)
    name = iox2.ServiceName.new("ins/v1/navigation/solution")
    while True:
        try:
            return (
                node.service_builder(name)
                # One sample carries a batch of solutions (up to 8, `TopicSpec::batch`).
                .publish_subscribe(iox2.Slice[NavSolution])
                .enable_safe_overflow(False)
                .history_size(4096)
                .subscriber_max_buffer_size(4096)
                .subscriber_max_borrowed_samples(2)
                .max_publishers(2)
                .max_subscribers(8)
                .max_nodes(20)
                .open_with_attributes(verifier)
            )
        except iox2.PublishSubscribeOpenError as e:
            if "DoesNotExist" not in repr(e) or time.monotonic() > deadline:
                raise SystemExit(
                    "solution.py: cannot open ins/v1/navigation/solution: %r (is a run of "
                    "that domain alive, with the same INS_IOX2_ROOT and user?)" % (e,)
                )
            time.sleep(0.01)


# Solutions one sample carries at most (`TopicSpec::batch` of a data service).
MAX_BATCH = 8


def batch_of(sample):
    """The solutions of one sample, copied out of shared memory, in order."""
    payload = sample.payload()
    n = payload.len()
    # iceoryx2 0.10's Python binding gives a slice's length in bytes: more than a batch holds.
    if n > MAX_BATCH:
        n //= ctypes.sizeof(NavSolution)
    base = payload.as_ptr()
    size = ctypes.sizeof(NavSolution)
    return [
        NavSolution.from_buffer_copy(NavSolution.from_address(base + i * size))
        for i in range(n)
    ]


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--domain", default=os.environ.get("INS_DOMAIN", "default"))
    p.add_argument("--out", help="write the rows to this CSV file instead of stdout")
    p.add_argument("--timeout", type=float, default=30.0,
                   help="give up after this many seconds without the service or a sample")
    p.add_argument("--count", type=int, default=0, help="stop after this many solutions")
    args = p.parse_args()

    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    node = (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new("solution-py"))
        .config(domain_config(args.domain))
        .create(iox2.ServiceType.Ipc)
    )
    service = open_solution_service(node, time.monotonic() + args.timeout)
    # A buffer as deep as the history: a reader started late gets what it missed.
    subscriber = service.subscriber_builder().buffer_size(4096).create()
    out = open(args.out, "w") if args.out else sys.stdout
    out.write(HEADER_LINE + "\n")
    read = 0
    last_sample = time.monotonic()
    cycle = iox2.Duration.from_millis(5)
    try:
        while True:
            sample = subscriber.receive()
            if sample is None:
                if time.monotonic() - last_sample > args.timeout:
                    raise SystemExit("solution.py: no solution for %.0f s" % args.timeout)
                node.wait(cycle)
                continue
            solutions = batch_of(sample)
            sample.delete()
            last_sample = time.monotonic()
            done = False
            for n in solutions:
                if n.header.flags & HEADER_END_OF_STREAM:
                    done = True
                    break
                out.write(row(n) + "\n")
                read += 1
                if args.count and read >= args.count:
                    done = True
                    break
            if done:
                break
    except KeyboardInterrupt:
        pass
    finally:
        out.flush()
    print("solution.py: %d solutions read" % read, file=sys.stderr)


if __name__ == "__main__":
    main()
