"""A zenoh client in Python (eclipse-zenoh from PyPI) that receives the robot pose bridged by
the `bridge` node and decodes the project's wire format (messages/src/codec.rs)."""
import argparse
import json
import struct
import sys
import time

import zenoh


def decode_pose(b: bytes):
    # b"VNT" | tag u8 (2 = RobotPose) | version u8 (2) | header (seq u64, stamp u64, frame 32 B)
    # | pose (position 3 f64, orientation xyzw 4 f64) | command_stamp_ns u64
    assert b[:3] == b"VNT", b[:3]
    assert b[3] == 2, f"tag {b[3]}"
    assert b[4] == 2, f"wire version {b[4]}"
    assert len(b) == 5 + 48 + 56 + 8, f"{len(b)} bytes"
    seq, stamp = struct.unpack_from("<QQ", b, 5)
    x, y, z, qx, qy, qz, qw = struct.unpack_from("<7d", b, 5 + 16 + 32)
    # The stamp of the last action command the robot executed (0: none yet).
    struct.unpack_from("<Q", b, 5 + 48 + 56)
    return seq, stamp, (x, y, z), (qx, qy, qz, qw)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--stack", required=True)
    ap.add_argument("--count", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=30.0)
    a = ap.parse_args()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([a.connect]))
    t0 = time.time()
    # The bridge may still be starting: a client retries until it listens (zenoh.open in
    # client mode fails at once when no endpoint answers).
    while True:
        try:
            session = zenoh.open(conf)
            break
        except zenoh.ZError as e:
            if time.time() - t0 > a.timeout:
                print(f"zenoh (python): {a.connect} did not answer within {a.timeout} s: {e}", file=sys.stderr)
                return 1
            time.sleep(0.2)
    sub = session.declare_subscriber(f"vnt/{a.stack}/robot/pose")
    got = []
    while len(got) < a.count and time.time() - t0 < a.timeout:
        s = sub.try_recv()
        if s is None:
            time.sleep(0.02)
            continue
        seq, stamp, p, q = decode_pose(s.payload.to_bytes())
        assert abs(sum(v * v for v in q) - 1.0) < 1e-6, q
        got.append(seq)
    session.close()
    if len(got) < a.count:
        print(f"zenoh (python): only {len(got)} poses within {a.timeout} s", file=sys.stderr)
        return 1
    print(f"zenoh (python): received {len(got)} robot poses from vnt/{a.stack}/robot/pose, seq {got}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
