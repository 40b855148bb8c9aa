"""A ROS 2 robot for the stack, in rclpy over Fast DDS: no code of this project on its side.

It plays a depth camera and a base the way ROS 2 drivers do. First the camera replays a
recorded exploration (a TUM RGB-D layout sequence written by `vnt sim tum`) as
`sensor_msgs/Image` (16UC1 millimetres) with its `CameraInfo`, and the base publishes its pose
as `geometry_msgs/PoseStamped`. Then the base stands at an episode's start, a goal goes out on
`/goal_pose` as RViz's goal tool sends it (after `/vnt/exploration_done`, which announces
the exploration as the planner's context), and the base executes whatever arrives on `/cmd_vel`:
it integrates the twist and slides along walls as the simulator does (its navigability map,
written by `vnt sim tum --nav-map`). Exits 0 when the episode's outcome says the goal was reached, the
base really is there, and `nav_msgs/Path` plans arrived.
"""

import argparse
import json
import math
import sys
import time

import numpy as np
import png
import rclpy
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy, HistoryPolicy
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Empty, String

SUCCESS_RADIUS_M = 0.2


def read_tum(directory):
    def rows(name):
        with open(f"{directory}/{name}") as f:
            return [ln.split() for ln in f if ln.strip() and not ln.startswith("#")]

    poses = [(float(r[0]), [float(v) for v in r[1:8]]) for r in rows("groundtruth.txt")]
    frames = []
    for stamp, name in ((float(r[0]), r[1]) for r in rows("depth.txt")):
        pose = min(poses, key=lambda p: abs(p[0] - stamp))
        if abs(pose[0] - stamp) <= 0.02:
            frames.append((f"{directory}/{name}", pose[1]))
    return frames


def yaw_of_optical(q):
    """Heading of a camera whose optical frame (z forward) has orientation q = (x, y, z, w)."""
    x, y, z, w = q
    # The optical z axis in the world: the third column of the rotation matrix.
    fx = 2 * (x * z + w * y)
    fy = 2 * (y * z - w * x)
    return math.atan2(fy, fx)


class NavMap:
    def __init__(self, yaml_path):
        meta = {}
        with open(yaml_path) as f:
            for ln in f:
                k, _, v = ln.partition(":")
                meta[k.strip()] = v.strip()
        self.res = float(meta["resolution"])
        self.origin = [float(v) for v in meta["origin"].strip("[]").split(",")[:2]]
        pgm = yaml_path.rsplit("/", 1)[0] + "/" + meta["image"]
        with open(pgm, "rb") as f:
            data = f.read()
        parts = data.split(maxsplit=4)
        self.w, self.h = int(parts[1]), int(parts[2])
        self.pixels = np.frombuffer(parts[4][: self.w * self.h], dtype=np.uint8).reshape(self.h, self.w)

    def free(self, x, y):
        c = int(math.floor((x - self.origin[0]) / self.res))
        r = self.h - 1 - int(math.floor((y - self.origin[1]) / self.res))
        return 0 <= c < self.w and 0 <= r < self.h and self.pixels[r, c] > 200


class Robot(Node):
    def __init__(self, a):
        super().__init__("vnt_test_robot")
        self.a = a
        sensor = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        self.image_pub = self.create_publisher(Image, "/camera/depth/image_raw", sensor)
        self.info_pub = self.create_publisher(CameraInfo, "/camera/depth/camera_info", sensor)
        self.pose_pub = self.create_publisher(PoseStamped, "/robot_pose", sensor)
        self.goal_pub = self.create_publisher(PoseStamped, "/goal_pose", 10)
        self.done_pub = self.create_publisher(Empty, "/vnt/exploration_done", 10)
        self.create_subscription(Twist, "/cmd_vel", self.on_twist, 10)
        self.create_subscription(Path, "/vnt/plan", self.on_plan, 10)
        self.create_subscription(Path, "/vnt/robot_path", self.on_path, 10)
        latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.create_subscription(String, "/vnt/episode", self.on_episode, latched)
        self.twist = (0.0, 0.0)
        self.twists = 0
        self.plans = 0
        self.robot_paths = 0
        self.outcome = None
        self.started = False
        self.context_event = None
        self.collisions = 0
        self.driven_m = 0.0
        self.pose = None  # x, y, yaw of the base

    def on_twist(self, m):
        self.twist = (m.linear.x, m.angular.z)
        self.twists += 1

    def on_plan(self, m):
        if m.poses:
            self.plans += 1

    def on_path(self, m):
        self.robot_paths += 1

    def on_episode(self, m):
        e = json.loads(m.data)
        if e["kind"] == "ContextComplete":
            self.context_event = e
        elif e["kind"] == "Started":
            self.started = True
            self.context_before_start = self.context_event is not None
        elif e["kind"] in ("Finished", "Aborted", "GoalUnreachable"):
            self.outcome = e

    def stamp(self):
        return self.get_clock().now().to_msg()

    def publish_pose(self, stamp):
        x, y, yaw = self.pose
        m = PoseStamped()
        m.header.stamp = stamp
        m.header.frame_id = "map"
        m.pose.position.x, m.pose.position.y = x, y
        m.pose.orientation.z, m.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        self.pose_pub.publish(m)

    def camera_info(self, stamp, k):
        m = CameraInfo()
        m.header.stamp = stamp
        m.header.frame_id = "camera_depth_optical_frame"
        m.width, m.height = k["width"], k["height"]
        m.distortion_model = "plumb_bob"
        m.d = [0.0] * 5
        # ROS puts pixel centres at integers; the sequence's intrinsics at u + 0.5.
        cx, cy = k["cx"] - 0.5, k["cy"] - 0.5
        m.k = [k["fx"], 0.0, cx, 0.0, k["fy"], cy, 0.0, 0.0, 1.0]
        m.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        m.p = [k["fx"], 0.0, cx, 0.0, 0.0, k["fy"], cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        return m

    def step_base(self, dt, nav):
        v, w = self.twist
        x, y, yaw = self.pose
        yaw += w * dt
        nx, ny = x + v * dt * math.cos(yaw), y + v * dt * math.sin(yaw)
        if v != 0.0 and not nav.free(nx, ny):
            # Habitat's sliding, as the simulator the planner learnt in: a blocked increment
            # is retried along x and along y alone.
            self.collisions += 1
            if nav.free(nx, y):
                ny = y
            elif nav.free(x, ny):
                nx = x
            else:
                nx, ny = x, y
        self.driven_m += math.hypot(nx - x, ny - y)
        self.pose = (nx, ny, math.atan2(math.sin(yaw), math.cos(yaw)))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--sequence", required=True)
    p.add_argument("--nav-map", required=True)
    p.add_argument("--episodes", default="data/val_episodes_v1.json")
    p.add_argument("--episode", type=int, default=0, help="index among the sequence's bag's episodes")
    p.add_argument("--bag", type=int, default=0)
    p.add_argument("--rate-hz", type=float, default=30.0)
    p.add_argument("--timeout", type=float, default=300.0)
    a = p.parse_args()

    with open(f"{a.sequence}/intrinsics.json") as f:
        k = json.load(f)
    frames = read_tum(a.sequence)
    nav = NavMap(a.nav_map)
    episodes = [e for e in json.load(open(a.episodes))["episodes"] if e["bag"] == a.bag]
    ep = episodes[a.episode]
    rclpy.init()
    robot = Robot(a)
    t_start = time.monotonic()

    # Discovery: wait until the bridge has subscribed to the camera.
    while robot.image_pub.get_subscription_count() == 0:
        rclpy.spin_once(robot, timeout_sec=0.1)
        if time.monotonic() - t_start > 60:
            print("ros2_robot: no subscriber on /camera/depth/image_raw within 60 s", file=sys.stderr)
            return 1
    time.sleep(1.0)

    # Bad input first, which the bridge must count and survive: a colour image, a depth image
    # whose size disagrees with its CameraInfo, and a goal in a frame nobody publishes.
    stamp = robot.stamp()
    tx, ty, tz, qx, qy, qz, qw = frames[0][1]
    robot.pose = (tx, ty, yaw_of_optical((qx, qy, qz, qw)))
    robot.publish_pose(stamp)
    robot.info_pub.publish(robot.camera_info(stamp, k))
    time.sleep(0.2)
    for encoding, w, h, bpp in (("rgb8", k["width"], k["height"], 3), ("16UC1", 10, 10, 2)):
        bad = Image()
        bad.header.stamp = stamp
        bad.header.frame_id = "camera_depth_optical_frame"
        bad.height, bad.width, bad.encoding, bad.step = h, w, encoding, w * bpp
        bad.data = bytes(w * h * bpp)
        robot.image_pub.publish(bad)
    lost = PoseStamped()
    lost.header.frame_id = "odom_nobody_publishes"
    lost.pose.orientation.w = 1.0
    robot.goal_pub.publish(lost)
    time.sleep(0.5)

    # The exploration: camera frames with the base pose at the same stamps.
    period = 1.0 / a.rate_hz
    for path, (tx, ty, tz, qx, qy, qz, qw) in frames:
        t0 = time.monotonic()
        _, _, rows, _ = png.Reader(filename=path).read_flat()
        depth = np.asarray(rows, dtype=np.uint16).reshape(k["height"], k["width"])
        # TUM depth is metres x 5000; 16UC1 is millimetres.
        mm = np.round(depth.astype(np.float64) / 5.0).astype("<u2")
        stamp = robot.stamp()
        robot.pose = (tx, ty, yaw_of_optical((qx, qy, qz, qw)))
        robot.publish_pose(stamp)
        img = Image()
        img.header.stamp = stamp
        img.header.frame_id = "camera_depth_optical_frame"
        img.height, img.width = k["height"], k["width"]
        img.encoding = "16UC1"
        img.is_bigendian = 0
        img.step = 2 * k["width"]
        img.data = mm.tobytes()
        robot.image_pub.publish(img)
        robot.info_pub.publish(robot.camera_info(stamp, k))
        rclpy.spin_once(robot, timeout_sec=0.0)
        time.sleep(max(0.0, period - (time.monotonic() - t0)))
    print(f"ros2_robot: played {len(frames)} frames in {time.monotonic() - t_start:.1f} s", file=sys.stderr)
    # The exploration is over: the bridge announces the frames as the planner's context.
    robot.done_pub.publish(Empty())

    # The episode: the base at the start, a goal from the "goal tool", /cmd_vel executed.
    s = ep["start"]
    robot.pose = (s["x"], s["y"], s["heading"])
    goal = PoseStamped()
    goal.header.frame_id = "map"
    goal.pose.position.x, goal.pose.position.y = ep["goal"]
    goal.pose.orientation.w = 1.0
    last = time.monotonic()
    reported = last
    # The base stands at the start for a second (the bridge reports its pose at 10 Hz), then
    # the goal goes out once, as a click on RViz's goal tool: a second would replace it.
    while time.monotonic() - last < 1.0:
        robot.publish_pose(robot.stamp())
        rclpy.spin_once(robot, timeout_sec=0.01)
    last = time.monotonic()
    goal.header.stamp = robot.stamp()
    robot.goal_pub.publish(goal)
    while robot.outcome is None:
        now = time.monotonic()
        robot.step_base(now - last, nav)
        last = now
        robot.publish_pose(robot.stamp())
        rclpy.spin_once(robot, timeout_sec=0.01)
        if now - reported > 5.0:
            x, y, yaw = robot.pose
            print(f"ros2_robot: base at ({x:.2f}, {y:.2f}, {yaw:.2f}), {robot.driven_m:.1f} m driven, {robot.plans} plans, {robot.collisions} wall contacts", file=sys.stderr)
            reported = now
        if now - t_start > a.timeout:
            print(f"ros2_robot: no outcome within {a.timeout} s ({robot.twists} twists, {robot.plans} plans)", file=sys.stderr)
            return 1
    x, y, _ = robot.pose
    off = math.hypot(x - ep["goal"][0], y - ep["goal"][1])
    summary = {
        "episode": ep["id"],
        "outcome": robot.outcome,
        "context": robot.context_event,
        "base_to_goal_m": off,
        "driven_m": robot.driven_m,
        "geodesic_m": ep["geodesic_m"],
        "twists": robot.twists,
        "plans": robot.plans,
        "robot_paths": robot.robot_paths,
        "wall_contacts": robot.collisions,
        "seconds": time.monotonic() - t_start,
    }
    print(json.dumps(summary))
    reached = robot.outcome["kind"] == "Finished" and robot.outcome["success"] and off <= SUCCESS_RADIUS_M + 0.05
    # The goal was planned with the whole announced exploration.
    whole_context = robot.context_event is not None and robot.context_event["success"] and getattr(robot, "context_before_start", False)
    # The stack's account of the episode is the base's: its path length is what the base drove.
    same_path = abs(robot.outcome["path_length_m"] - robot.driven_m) < 0.3
    ok = reached and robot.plans > 0 and whole_context and same_path
    if not ok:
        print(f"ros2_robot: reached {reached}, plans {robot.plans}, whole context before the goal {whole_context}, path as driven {same_path}", file=sys.stderr)
    robot.destroy_node()
    rclpy.shutdown()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
