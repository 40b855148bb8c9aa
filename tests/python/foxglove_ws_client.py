"""Connects to `vnt node foxglove` as the Foxglove app would, with clients no one here wrote
(`websockets` for the protocol's transport, `protobuf` to decode with the schemas the server
advertises), subscribes to the depth frames and robot poses, and decodes one of each."""
import argparse
import asyncio
import base64
import json
import math
import struct
import sys

import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory


def message_class(schema_name: str, schema_b64: str):
    """The protobuf class of `schema_name` from the advertised FileDescriptorSet."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


async def run(url: str, timeout: float) -> None:
    wanted = {"/camera/depth": "foxglove.RawImage", "/robot/pose": "foxglove.PoseInFrame", "/camera/depth/calibration": "foxglove.CameraCalibration"}
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        channels, subscribed, decoded = {}, {}, {}
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while len(decoded) < len(wanted):
            left = deadline - loop.time()
            assert left > 0, f"within {timeout} s: advertised {sorted(c['topic'] for c in channels.values())}, decoded {sorted(decoded)}"
            msg = await asyncio.wait_for(ws.recv(), left)
            if isinstance(msg, str):
                op = json.loads(msg)
                if op["op"] == "serverInfo":
                    # Read-only: no client publishing, services or parameters.
                    assert not {"clientPublish", "services", "parameters"} & set(op.get("capabilities", [])), op
                if op["op"] == "advertise":
                    for ch in op["channels"]:
                        channels[ch["id"]] = ch
                        if ch["topic"] in wanted and ch["topic"] not in subscribed.values():
                            assert ch["schemaName"] == wanted[ch["topic"]], ch
                            assert ch["encoding"] == "protobuf", ch
                            sub = len(subscribed) + 1
                            subscribed[sub] = ch["topic"]
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub, "channelId": ch["id"]}]}))
                continue
            # Binary: opcode 1 (message data), subscription id, receive timestamp, payload.
            if msg[0] != 1:
                continue
            sub, _ = struct.unpack_from("<IQ", msg, 1)
            topic = subscribed[sub]
            ch = next(c for c in channels.values() if c["topic"] == topic)
            m = message_class(ch["schemaName"], ch["schema"]).FromString(msg[13:])
            decoded[topic] = m
        img, pose, cal = decoded["/camera/depth"], decoded["/robot/pose"], decoded["/camera/depth/calibration"]
        assert img.encoding == "32FC1" and img.width == 272 and img.height == 160, (img.encoding, img.width, img.height)
        assert len(img.data) == img.width * img.height * 4 == img.step * img.height
        depth = struct.unpack(f"<{img.width * img.height}f", img.data)
        valid = [d for d in depth if d > 0 and math.isfinite(d)]
        assert len(valid) > img.width, "a depth frame with almost no valid pixels"
        q = pose.pose.orientation
        assert abs(q.x**2 + q.y**2 + q.z**2 + q.w**2 - 1) < 1e-6, q
        assert pose.frame_id == "map"
        assert (cal.width, cal.height, cal.frame_id) == (img.width, img.height, img.frame_id), (cal.width, cal.height, cal.frame_id)
        print(f"foxglove (python): {url}: depth {img.width}x{img.height} mean {sum(valid) / len(valid):.2f} m, pose ({pose.pose.position.x:.2f}, {pose.pose.position.y:.2f}), fx {cal.K[0]:.1f}")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--timeout", type=float, default=60)
    a = p.parse_args()
    # The node may still be starting: retry the connection for a while.
    for attempt in range(40):
        try:
            asyncio.run(run(a.url, a.timeout))
            return
        except (ConnectionRefusedError, OSError) as e:
            if attempt == 39:
                raise
            print(f"waiting for {a.url}: {e}", file=sys.stderr)
            asyncio.run(asyncio.sleep(0.5))


if __name__ == "__main__":
    main()
