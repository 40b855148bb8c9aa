//! What the two processes of `vnt bench ipc` agree on: the transports, the topic, and
//! where a frame carries its stamp.

use messages::{DepthFrameHeader, Topic};

/// The benchmark's topic: a sensor stream, as `camera/depth` is.
pub(super) const TOPIC: Topic<DepthFrameHeader> = Topic::stream("bench/depth");

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Transport {
    /// Two processes, one shared page, the receiver asleep on a futex between messages.
    FloorFutex,
    /// The same with the receiver spinning on the page.
    FloorSpin,
    /// The stack's iceoryx2 transport, the subscriber asleep in `Context::wait`.
    Iceoryx2Event,
    /// iceoryx2 with `Context::set_spin`: the subscriber busy-polls its queue.
    Iceoryx2Polling,
    /// The stack's zenoh transport, two peers over loopback TCP, shared memory off.
    ZenohTcp,
    /// The same two peers with zenoh's shared-memory transport (payloads of 3 KB and more).
    ZenohShm,
    /// A Unix-domain stream socket: the frame copied through the kernel.
    UdsCopy,
}

impl Transport {
    pub(super) fn name(self) -> &'static str {
        match self {
            Transport::FloorFutex => "floor-futex",
            Transport::FloorSpin => "floor-spin",
            Transport::Iceoryx2Event => "iceoryx2-event",
            Transport::Iceoryx2Polling => "iceoryx2-polling",
            Transport::ZenohTcp => "zenoh-tcp",
            Transport::ZenohShm => "zenoh-shm",
            Transport::UdsCopy => "uds-copy",
        }
    }

    /// Event-driven transports run beside a futex floor of their own: the same two processes
    /// hand a stamp through a shared page half a period before each frame, so the ratio of
    /// the two compares like with like (placement and idle depth change from run to run).
    pub(super) fn paired_floor(self) -> bool {
        matches!(self, Transport::Iceoryx2Event | Transport::ZenohTcp | Transport::ZenohShm | Transport::UdsCopy)
    }

    /// The zenoh configuration of both peers (`None`: not zenoh).
    pub(super) fn zenoh(self, listen: &[&str], connect: &[&str]) -> Option<transport::ZenohConfig> {
        let shared_memory = match self {
            Transport::ZenohTcp => false,
            Transport::ZenohShm => true,
            _ => return None,
        };
        Some(transport::ZenohConfig { shared_memory, ..transport::ZenohConfig::peer(listen, connect) })
    }

    /// Floors carry a stamp, no payload: they run once per rate.
    pub(super) fn has_payload(self) -> bool {
        !matches!(self, Transport::FloorFutex | Transport::FloorSpin)
    }
}

/// Floats at the head of every frame that carry the hand-over stamp.
pub(super) const STAMP_FLOATS: usize = 3;

/// Writes the hand-over stamp into the first three floats, 21 bits each as whole numbers, so
/// that every float is a valid depth (zenoh's decoder checks them).
pub(super) fn put_stamp(d: &mut [f32], stamp: u64) {
    for (k, x) in d[..STAMP_FLOATS].iter_mut().enumerate() {
        *x = ((stamp >> (21 * k)) & 0x1f_ffff) as f32;
    }
}

/// The stamp `put_stamp` wrote.
pub(super) fn stamp_of(p: &[f32]) -> u64 {
    p[..STAMP_FLOATS].iter().enumerate().map(|(k, &x)| (x as u64) << (21 * k)).sum()
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_stamp_survives_the_floats_and_each_is_a_valid_depth() {
        for stamp in [0u64, 1, 123_456_789_012_345, (1 << 63) - 1] {
            let mut d = [7.0f32; 6];
            super::put_stamp(&mut d, stamp);
            assert!(d.iter().all(|x| x.is_finite() && *x >= 0.0));
            assert_eq!(super::stamp_of(&d), stamp);
            assert_eq!(d[3..], [7.0; 3]);
        }
    }
}
