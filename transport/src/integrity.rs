//! End-to-end checksums for zenoh samples.
//!
//! TCP's own checksum does not cover what a sender writes wrongly: zenoh 1.10 tearing down a
//! congested transport can leave a batch cut short on the wire, and the receiver then
//! decodes a later message's bytes as the rest of it (seen in the network-fault test as a
//! keyframe embedding full of NaN behind a valid recovery tag). So every sample this crate
//! publishes carries a CRC-32 of its key and payload in its attachment, next to its recovery
//! tag on command topics, and a subscriber drops a sample that does not match the key it
//! subscribed to and the payload it got: on a command topic that is a gap, which the
//! recovery layer fills from the publisher's history. The key is in the sum because a
//! sample delivered under the wrong key is as wrong as a changed one (a pose once reached a
//! monitor on `planner/actions` after a link came back).

use crate::recovery::{Tag, TAG_LEN};

/// The attachment of an untagged (stream) sample: this magic, then the CRC.
const CRC_MAGIC: &[u8; 4] = b"VNTc";
const CRC_LEN: usize = 4;

/// What a sample's attachment says about it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct Seal {
    /// The recovery tag (command topics).
    pub tag: Option<Tag>,
    /// The CRC-32 of the key and the payload; `None` from publishers that send none
    /// (foreign clients).
    pub crc: Option<u32>,
}

fn crc(key: &str, payload: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(key.as_bytes());
    h.update(payload);
    h.finalize()
}

impl Seal {
    /// The seal of `payload` as sent on `key`, with `tag` on command topics.
    pub fn of(tag: Option<Tag>, key: &str, payload: &[u8]) -> Self {
        Self { tag, crc: Some(crc(key, payload)) }
    }

    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(TAG_LEN + CRC_LEN);
        match self.tag {
            Some(t) => out.extend_from_slice(&t.encode()),
            None if self.crc.is_some() => out.extend_from_slice(CRC_MAGIC),
            None => {}
        }
        if let Some(c) = self.crc {
            out.extend_from_slice(&c.to_le_bytes());
        }
        out
    }

    /// Anything that is not one of our attachments is an empty seal: a foreign publisher's
    /// sample is delivered as it comes. A bare 20-byte tag is a peer that sends no CRC.
    pub fn decode(b: &[u8]) -> Self {
        let crc = |r: &[u8]| <[u8; CRC_LEN]>::try_from(r).ok().map(u32::from_le_bytes);
        match b.len() {
            n if n == TAG_LEN + CRC_LEN => match Tag::decode(&b[..TAG_LEN]) {
                Some(tag) => Self { tag: Some(tag), crc: crc(&b[TAG_LEN..]) },
                None => Self::default(),
            },
            TAG_LEN => Self { tag: Tag::decode(b), crc: None },
            n if n == CRC_MAGIC.len() + CRC_LEN && &b[..CRC_MAGIC.len()] == CRC_MAGIC => Self { tag: None, crc: crc(&b[CRC_MAGIC.len()..]) },
            _ => Self::default(),
        }
    }

    /// False only when the seal carries a CRC that `key` and `payload` do not match.
    pub fn intact(&self, key: &str, payload: &[u8]) -> bool {
        self.crc.is_none_or(|c| crc(key, payload) == c)
    }
}

/// What a zenoh sample's attachment says: its recovery tag and CRC, where it has them.
pub(crate) fn seal_of(sample: &zenoh::sample::Sample) -> Seal {
    sample.attachment().map(|a| Seal::decode(&a.to_bytes())).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    const KEY: &str = "vnt/robot/perception/embeddings";

    #[test]
    fn seals_round_trip_and_catch_a_changed_byte_or_key() {
        let payload: Vec<u8> = (0..32_768u32).map(|i| (i * 7 % 251) as u8).collect();
        for tag in [None, Some(Tag { source: 0xfeed, seq: 42 })] {
            let seal = Seal::of(tag, KEY, &payload);
            let back = Seal::decode(&seal.encode());
            assert_eq!(back, seal);
            assert!(back.intact(KEY, &payload));
            let mut bad = payload.clone();
            bad[20_000] ^= 0x10;
            assert!(!back.intact(KEY, &bad), "one flipped bit is caught");
            assert!(!back.intact(KEY, &payload[..payload.len() - 1]), "a short payload is caught");
            assert!(!back.intact("vnt/robot/planner/actions", &payload), "another topic's sample is caught");
        }
    }

    #[test]
    fn foreign_and_older_attachments_check_nothing() {
        let payload = b"any bytes";
        for foreign in [&b""[..], b"hello", b"VNTc12", &[0u8; 24]] {
            let s = Seal::decode(foreign);
            assert_eq!(s, Seal::default(), "{foreign:?}");
            assert!(s.intact(KEY, payload));
        }
        let tag = Tag { source: 3, seq: 9 };
        let older = Seal::decode(&tag.encode());
        assert_eq!(older, Seal { tag: Some(tag), crc: None }, "a tag without a CRC is still a tag");
        assert!(older.intact(KEY, payload));
    }
}
