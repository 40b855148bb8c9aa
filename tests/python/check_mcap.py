"""Reads a log written by the `logger` node with the official `mcap` Python package (a reader
no one here wrote) and checks the Foxglove schemas and the depth payload."""
import base64
import json
import sys

from mcap.reader import make_reader


def main(path: str) -> None:
    counts = {}
    depth_ok = 0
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
            if schema.name == "foxglove.PoseInFrame":
                q = body["pose"]["orientation"]
                norm = sum(q[k] ** 2 for k in "xyzw")
                assert abs(norm - 1.0) < 1e-6, q
    assert depth_ok > 0, f"{path}: no depth frames: {counts}"
    assert any(s == "foxglove.PoseInFrame" for (_, s) in counts), counts
    print(f"mcap (python): {path}: " + ", ".join(f"{t} [{s}] x{n}" for (t, s), n in sorted(counts.items())))


if __name__ == "__main__":
    main(sys.argv[1])
