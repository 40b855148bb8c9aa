"""Reads a log written by the `logger` node with the official `mcap` Python package (a reader
no one here wrote) and checks the Foxglove schemas, the depth payload, and that each depth
frame's calibration and transform agree with it: the same frame, size and stamp, and a
projected pixel in front of the camera and above the floor."""
import base64
import json
import struct
import sys

from mcap.reader import make_reader


# What a demo log holds for Foxglove's panels, by schema, and the run's metadata.
DEMO_SCHEMAS = {"foxglove.RawImage", "foxglove.CameraCalibration", "foxglove.FrameTransforms", "foxglove.PoseInFrame", "foxglove.PosesInFrame", "foxglove.Grid", "foxglove.Log"}
DEMO_METADATA = {"run": {"stack", "manifest", "commit"}, "digests": {"planner", "encoder", "bags"}}


def main(path: str, demo: bool) -> None:
    counts = {}
    depth_ok = 0
    images, calibrations, transforms = {}, {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, f"{path}: no summary section (file not finished)"
        for schema, channel, message in reader.iter_messages():
            counts[(channel.topic, schema.name)] = counts.get((channel.topic, schema.name), 0) + 1
            assert channel.message_encoding == "json", channel
            body = json.loads(message.data)
            if schema.name == "foxglove.RawImage":
                raw = base64.b64decode(body["data"])
                assert body["encoding"] == "32FC1", body["encoding"]
                assert len(raw) == body["width"] * body["height"] * 4 == body["step"] * body["height"], (len(raw), body["width"], body["height"])
                depth_ok += 1
                stamp = (body["timestamp"]["sec"], body["timestamp"]["nsec"])
                images[stamp] = (body, raw)
                assert "vnt_wire" in body, "the log keeps every message's wire frame"
            if schema.name == "foxglove.CameraCalibration":
                calibrations[(body["timestamp"]["sec"], body["timestamp"]["nsec"])] = body
            if schema.name == "foxglove.FrameTransforms":
                for t in body["transforms"]:
                    q = t["rotation"]
                    assert abs(sum(q[k] ** 2 for k in "xyzw") - 1.0) < 1e-6, t
                    transforms[(t["timestamp"]["sec"], t["timestamp"]["nsec"], t["child_frame_id"])] = t
            if schema.name == "foxglove.PoseInFrame":
                q = body["pose"]["orientation"]
                norm = sum(q[k] ** 2 for k in "xyzw")
                assert abs(norm - 1.0) < 1e-6, q
    assert depth_ok > 0, f"{path}: no depth frames: {counts}"
    assert any(s == "foxglove.PoseInFrame" for (_, s) in counts), counts
    projected = 0
    for stamp, (img, raw) in images.items():
        cal = calibrations.get(stamp)
        assert cal is not None, f"depth frame at {stamp} has no calibration"
        assert (cal["width"], cal["height"], cal["frame_id"]) == (img["width"], img["height"], img["frame_id"]), (cal, img["frame_id"])
        tf = transforms.get(stamp + (img["frame_id"],))
        assert tf is not None and tf["parent_frame_id"] == "map", f"depth frame at {stamp} has no map -> {img['frame_id']} transform"
        # The bottom row's centre pixel, projected to the map with the logged K and transform.
        w, h = img["width"], img["height"]
        u, v = w // 2, h - 1
        d = struct.unpack_from("<f", raw, 4 * (v * w + u))[0]
        if not d > 0:
            continue
        K = cal["K"]
        p = ((u - K[2]) / K[0] * d, (v - K[5]) / K[4] * d, d)
        q, t = tf["rotation"], tf["translation"]
        x, y, z, qw = q["x"], q["y"], q["z"], q["w"]
        # Rotation matrix row 3 (the map's z) of the unit quaternion.
        zrow = (2 * (x * z - qw * y), 2 * (y * z + qw * x), 1 - 2 * (x * x + y * y))
        wz = t["z"] + sum(a * b for a, b in zip(zrow, p))
        assert -1e-3 < wz < t["z"], f"frame at {stamp}: bottom-centre pixel projects to z = {wz} (camera at {t['z']})"
        projected += 1
    assert projected > 0, "no depth frame had a valid bottom-centre pixel"
    if demo:
        missing = DEMO_SCHEMAS - {s for (_, s) in counts}
        assert not missing, f"{path}: no {sorted(missing)}"
        with open(path, "rb") as f:
            meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
        for name, keys in DEMO_METADATA.items():
            assert name in meta and keys <= set(meta[name]), f"{path}: metadata {name} lacks {keys - set(meta.get(name, {}))}"
        assert "[[node]]" in meta["run"]["manifest"], "the manifest recorded is the stack's"
        assert all(v.startswith("sha256:") for v in meta["digests"].values()), meta["digests"]
    print(f"mcap (python): {path}: " + ", ".join(f"{t} [{s}] x{n}" for (t, s), n in sorted(counts.items())))


if __name__ == "__main__":
    args = sys.argv[1:]
    main(args[-1], "--demo" in args)
