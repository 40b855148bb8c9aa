//! ROS 2 (Jazzy) messages as serde structs. CDR writes a struct's fields in declaration
//! order with no names, so each struct is its `.msg` definition field for field; a field out
//! of order is a wire incompatibility, which the tests below catch against bytes rclpy wrote.

use serde::{Deserialize, Serialize};

/// A ROS 2 message type: its package and name (`sensor_msgs/Image`).
pub trait RosMessage: Serialize + for<'de> Deserialize<'de> + 'static {
    const PACKAGE: &'static str;
    const NAME: &'static str;
}

macro_rules! ros_message {
    ($t:ty, $pkg:literal, $name:literal) => {
        impl RosMessage for $t {
            const PACKAGE: &'static str = $pkg;
            const NAME: &'static str = $name;
        }
    };
}

/// `builtin_interfaces/Time`: seconds and nanoseconds since the Unix epoch (or since the
/// simulation started).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    pub fn from_ns(ns: u64) -> Self {
        Self { sec: (ns / 1_000_000_000).min(i32::MAX as u64) as i32, nanosec: (ns % 1_000_000_000) as u32 }
    }

    /// None before the epoch, or with a nanosecond field of a second or more.
    pub fn to_ns(self) -> Option<u64> {
        (self.sec >= 0 && self.nanosec < 1_000_000_000).then(|| self.sec as u64 * 1_000_000_000 + self.nanosec as u64)
    }
}

/// `std_msgs/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `sensor_msgs/Image`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    pub data: serde_bytes::ByteBuf,
}
ros_message!(Image, "sensor_msgs", "Image");

/// `sensor_msgs/RegionOfInterest`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

/// `sensor_msgs/CameraInfo`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    /// Row-major 3 x 3 intrinsics: fx 0 cx / 0 fy cy / 0 0 1, pixel centres at integers.
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}
ros_message!(CameraInfo, "sensor_msgs", "CameraInfo");

/// `geometry_msgs/Point` and `geometry_msgs/Vector3` (the same layout).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/Quaternion`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }
    }
}

/// `geometry_msgs/Pose`; also `geometry_msgs/Transform` (translation, rotation).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

/// `geometry_msgs/PoseStamped`: what RViz's and Foxglove's goal tools send.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}
ros_message!(PoseStamped, "geometry_msgs", "PoseStamped");

/// `geometry_msgs/TransformStamped`: `header.frame_id` from `child_frame_id`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Pose,
}

/// `tf2_msgs/TFMessage`, on `/tf` and `/tf_static`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}
ros_message!(TfMessage, "tf2_msgs", "TFMessage");

/// `nav_msgs/Path`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Path {
    pub header: Header,
    pub poses: Vec<PoseStamped>,
}
ros_message!(Path, "nav_msgs", "Path");

/// `geometry_msgs/Twist`: m/s and rad/s in the base frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}
ros_message!(Twist, "geometry_msgs", "Twist");

/// `std_msgs/Empty`: ROS 2's IDL gives an empty message one placeholder byte.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Empty {
    pub structure_needs_at_least_one_member: u8,
}
ros_message!(Empty, "std_msgs", "Empty");

/// `std_msgs/String`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StringMsg {
    pub data: String,
}
ros_message!(StringMsg, "std_msgs", "String");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_convert_both_ways_and_out_of_range_fields_are_refused() {
        let t = Time::from_ns(1_766_000_000_123_456_789);
        assert_eq!((t.sec, t.nanosec), (1_766_000_000, 123_456_789));
        assert_eq!(t.to_ns(), Some(1_766_000_000_123_456_789));
        assert_eq!(Time { sec: -1, nanosec: 0 }.to_ns(), None);
        assert_eq!(Time { sec: 1, nanosec: 1_000_000_000 }.to_ns(), None);
    }

    /// Bytes rclpy 7.1.6 (Jazzy, Fast DDS) wrote with `rclpy.serialization.serialize_message`
    /// from messages with the values each test builds, after the 4-byte CDR header.
    /// Padding bytes are whatever rclpy's buffer held, so lengths and decoded values are
    /// compared, and the bytes everywhere but where this side writes padding.
    const RCLPY: &[(&str, &str)] = &[
        ("image", "000100008005436915cd5b071b00000063616d6572615f64657074685f6f70746963616c5f6672616d65005002000000030000000600000033324643310000000c000000180000000000003f0000a03f00000000000000400000e04000008242"),
        ("camera_info", "0001000000000000000000000400000063616d0002000000030000000a000000706c756d625f626f6200000005000000000000009a9999999999b93f000000000000000000000000000000000000000000000000000000000000000000000000000059400000000000000000000000000000f03f00000000000000000000000000405940000000000000e03f00000000000000000000000000000000000000000000f03f000000000000f03f000000000000000000000000000000000000000000000000000000000000f03f000000000000000000000000000000000000000000000000000000000000f03f00000000000059400000000000000000000000000000f03f000000000000000000000000000000000000000000405940000000000000e03f000000000000000000000000000000000000000000000000000000000000f03f000000000000000001000000000000000000000000000000000000000300000001"),
        ("pose_stamped", "000100000500000000000000040000006d617000000000000000f83f00000000000000c0000000000000000000000000000000000000000000000000333333333333e33f9a9999999999e93f"),
        ("path", "000100000000000000000000040000006d617000020000000500000000000000040000006d61700060deffd1000000000000f83f00000000000000c0000000000000000000000000000000000000000000000000333333333333e33f9a9999999999e93f0500000000000000040000006d617000000000000000f83f00000000000000c0000000000000000000000000000000000000000000000000333333333333e33f9a9999999999e93f"),
        ("twist", "00010000000000000000d03f0000000000000000000000000000000000000000000000000000000000000000000000000000e0bf"),
        ("string", "000100000600000068656c6c6f00"),
        ("empty", "0001000000550000"),
        ("transform_stamped", "000100000300000000000000040000006d6170000a000000626173655f6c696e6b00616c000000000000f03f0000000000000000000000000000000000000000000000000000000000000000333333333333e33f9a9999999999e93f"),
    ];

    fn rclpy(name: &str) -> Vec<u8> {
        let hex = RCLPY.iter().find(|(n, _)| *n == name).expect("golden message").1;
        let b: Vec<u8> = (0..hex.len()).step_by(2).map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex")).collect();
        assert_eq!(b[..4], [0, 1, 0, 0], "CDR little-endian encapsulation");
        b[4..].to_vec()
    }

    fn same_wire<M: Serialize + for<'de> Deserialize<'de> + PartialEq + std::fmt::Debug>(name: &str, expected: &M) {
        use byteorder::LittleEndian;
        let theirs = rclpy(name);
        let (decoded, _) = cdr_encoding::from_bytes::<M, LittleEndian>(&theirs).expect("decodes rclpy's bytes");
        assert_eq!(&decoded, expected, "{name}: rclpy's message decodes to the expected value");
        let ours = cdr_encoding::to_vec::<M, LittleEndian>(expected).expect("encodes");
        // rclpy pads the end of the buffer to 4 bytes.
        assert_eq!(ours.len().div_ceil(4) * 4, theirs.len().div_ceil(4) * 4, "{name}: lengths");
        let differ = ours.iter().zip(&theirs).filter(|(a, b)| a != b).count();
        let ours_zero_where_they_differ = ours.iter().zip(&theirs).all(|(a, b)| a == b || *a == 0);
        assert!(ours_zero_where_they_differ && differ <= 8, "{name}: {differ} bytes differ outside padding");
    }

    fn header(sec: i32, nanosec: u32, frame: &str) -> Header {
        Header { stamp: Time { sec, nanosec }, frame_id: frame.into() }
    }

    #[test]
    fn message_layouts_match_what_rclpy_writes() {
        let depth: Vec<u8> = [0.5f32, 1.25, 0.0, 2.0, 7.0, 65.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        same_wire(
            "image",
            &Image {
                header: header(1_766_000_000, 123_456_789, "camera_depth_optical_frame"),
                height: 2,
                width: 3,
                encoding: "32FC1".into(),
                is_bigendian: 0,
                step: 12,
                data: depth.into(),
            },
        );
        same_wire(
            "camera_info",
            &CameraInfo {
                header: header(0, 0, "cam"),
                height: 2,
                width: 3,
                distortion_model: "plumb_bob".into(),
                d: vec![0.1, 0.0, 0.0, 0.0, 0.0],
                k: [100.0, 0.0, 1.0, 0.0, 101.0, 0.5, 0.0, 0.0, 1.0],
                r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                p: [100.0, 0.0, 1.0, 0.0, 0.0, 101.0, 0.5, 0.0, 0.0, 0.0, 1.0, 0.0],
                binning_x: 1,
                binning_y: 0,
                roi: RegionOfInterest { width: 3, do_rectify: true, ..Default::default() },
            },
        );
        let ps = PoseStamped {
            header: header(5, 0, "map"),
            pose: Pose { position: Vector3 { x: 1.5, y: -2.0, z: 0.0 }, orientation: Quaternion { x: 0.0, y: 0.0, z: 0.6, w: 0.8 } },
        };
        same_wire("pose_stamped", &ps);
        same_wire("path", &Path { header: header(0, 0, "map"), poses: vec![ps.clone(), ps] });
        same_wire("twist", &Twist { linear: Vector3 { x: 0.25, ..Default::default() }, angular: Vector3 { z: -0.5, ..Default::default() } });
        same_wire("string", &StringMsg { data: "hello".into() });
        // rclpy writes the placeholder byte of an empty message as it finds it.
        let (e, _) = cdr_encoding::from_bytes::<Empty, byteorder::LittleEndian>(&rclpy("empty")).expect("empty decodes");
        assert_eq!(cdr_encoding::to_vec::<Empty, byteorder::LittleEndian>(&e).expect("encodes").len(), 1);
        // One element of `tf2_msgs/TFMessage` (PyPI has no tf2_msgs wheel for rclpy to write a whole one).
        same_wire(
            "transform_stamped",
            &TransformStamped {
                header: header(3, 0, "map"),
                child_frame_id: "base_link".into(),
                transform: Pose { position: Vector3 { x: 1.0, y: 0.0, z: 0.0 }, orientation: Quaternion { x: 0.0, y: 0.0, z: 0.6, w: 0.8 } },
            },
        );
    }
}
