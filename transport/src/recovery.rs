//! Gap recovery for zenoh command topics.
//!
//! zenoh drops a put that has no route at that moment: a link that is torn down and set up
//! again (a lease that expires on a starved machine, a cable pulled for a second) loses the
//! commands published in between, and `CongestionControl::Block` cannot help, since it only
//! holds back a full queue. So every command sample carries a [`Tag`] (the publisher's
//! random source id and a per-publisher sequence number) as its zenoh attachment, each
//! command publisher keeps its recent samples in a [`History`] that answers queries, and a
//! subscriber that sees a sequence number jump asks the publisher for the missing ones
//! before it delivers anything newer ([`Reorder`]). A loss at the end of a burst has no
//! later sample to reveal it, so each command publisher also sends a heartbeat, a tag
//! holding the last sequence number it sent, a few times a second on a key of its own; a
//! subscriber behind that number asks for the rest ([`Reorder::on_heartbeat`]). Streams are
//! not tagged: for them only the newest sample matters.

use std::collections::{BTreeMap, HashMap, VecDeque};

/// What a tagged sample's attachment holds: magic, source id, sequence number.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Tag {
    pub source: u64,
    pub seq: u64,
}

const MAGIC: &[u8; 4] = b"VNTs";
/// The magic of a history's first reply to an ask: the tag's `seq` is then the oldest
/// sequence number the history still holds (`u64::MAX`: none).
const KEPT_MAGIC: &[u8; 4] = b"VNTk";
pub(crate) const TAG_LEN: usize = 20;

impl Tag {
    pub fn encode(&self) -> [u8; TAG_LEN] {
        self.encode_with(MAGIC)
    }

    /// The tag of a history's first reply, saying it holds `self.seq` and later.
    pub fn encode_kept(&self) -> [u8; TAG_LEN] {
        self.encode_with(KEPT_MAGIC)
    }

    fn encode_with(&self, magic: &[u8; 4]) -> [u8; TAG_LEN] {
        let mut b = [0u8; TAG_LEN];
        b[..4].copy_from_slice(magic);
        b[4..12].copy_from_slice(&self.source.to_le_bytes());
        b[12..].copy_from_slice(&self.seq.to_le_bytes());
        b
    }

    /// `None` for anything that is not one of our tags (a sample from a foreign zenoh
    /// publisher is delivered as it comes).
    pub fn decode(b: &[u8]) -> Option<Self> {
        Self::decode_with(MAGIC, b)
    }

    /// A history's first reply (see [`Tag::encode_kept`]).
    pub fn decode_kept(b: &[u8]) -> Option<Self> {
        Self::decode_with(KEPT_MAGIC, b)
    }

    fn decode_with(magic: &[u8; 4], b: &[u8]) -> Option<Self> {
        if b.len() != TAG_LEN || &b[..4] != magic {
            return None;
        }
        let word = |r: std::ops::Range<usize>| b.get(r).and_then(|s| <[u8; 8]>::try_from(s).ok()).map(u64::from_le_bytes);
        Some(Self { source: word(4..12)?, seq: word(12..20)? })
    }
}

/// A publisher's recent samples, bounded in count and in bytes (keyframes carry depth
/// images), oldest evicted first.
#[derive(Debug)]
pub(crate) struct History<B> {
    samples: VecDeque<(u64, B, usize)>,
    bytes: usize,
    max_samples: usize,
    max_bytes: usize,
}

impl<B: Clone> History<B> {
    pub fn new(max_samples: usize, max_bytes: usize) -> Self {
        Self { samples: VecDeque::new(), bytes: 0, max_samples: max_samples.max(1), max_bytes }
    }

    pub fn push(&mut self, seq: u64, sample: B, len: usize) {
        self.samples.push_back((seq, sample, len));
        self.bytes += len;
        while self.samples.len() > self.max_samples || (self.bytes > self.max_bytes && self.samples.len() > 1) {
            if let Some((_, _, l)) = self.samples.pop_front() {
                self.bytes -= l;
            }
        }
    }

    /// The oldest sequence number kept, if any.
    pub fn oldest(&self) -> Option<u64> {
        self.samples.front().map(|(s, _, _)| *s)
    }

    /// The kept samples with `from <= seq <= to`, in order.
    pub fn range(&self, from: u64, to: u64) -> Vec<(u64, B)> {
        self.samples.iter().filter(|(s, _, _)| (from..=to).contains(s)).map(|(s, b, _)| (*s, b.clone())).collect()
    }
}

/// What the subscriber does with a tagged sample.
#[derive(Debug, PartialEq)]
pub(crate) enum Step<B> {
    /// Deliver these, in this order.
    Deliver(Vec<B>),
    /// Held until a recovery under way ends.
    Hold,
    /// Held; ask the source for `from..=to`, then call [`Reorder::recovered`].
    Recover { from: u64, to: u64 },
}

/// How far ahead of the next expected sequence number a sample or heartbeat may be. A
/// publisher sends commands a few times a second, so a larger jump is a forged or corrupt
/// tag: taking it would make the subscriber drop the real publisher's samples as old.
pub(crate) const MAX_GAP: u64 = 1 << 16;

/// Sources a subscriber orders at once; past that, the one heard least recently (and not
/// being recovered, where there is one) is forgotten, so a peer inventing source ids cannot
/// grow the subscriber without bound.
pub(crate) const MAX_SOURCES: usize = 256;

#[derive(Debug)]
struct Source<B> {
    next: u64,
    held: BTreeMap<u64, B>,
    /// The last sequence number of the recovery under way.
    recovering: Option<u64>,
    /// When it was last heard, in samples and heartbeats seen by this subscriber.
    heard: u64,
    /// Heartbeats heard from it: a recovery keeps asking a publisher that is still heard.
    beats: u64,
}

/// Per-source ordering: delivers each source's samples once and in sequence order, holding
/// newer ones while a gap is being recovered. Sequence numbers come from the network, so
/// none is trusted: one too far ahead ([`MAX_GAP`]) or at `u64::MAX` is dropped and counted
/// ([`Reorder::rejected`]).
#[derive(Debug)]
pub(crate) struct Reorder<B> {
    sources: HashMap<u64, Source<B>>,
    lost: u64,
    rejected: u64,
    tick: u64,
}

impl<B> Default for Reorder<B> {
    fn default() -> Self {
        Self { sources: HashMap::new(), lost: 0, rejected: 0, tick: 0 }
    }
}

/// Whether `seq` may follow a source whose next expected number is `next`.
fn plausible(next: u64, seq: u64) -> bool {
    seq != u64::MAX && seq.saturating_sub(next) < MAX_GAP
}

impl<B> Reorder<B> {
    /// Forgets one source if the table is full.
    fn make_room(&mut self) {
        if self.sources.len() < MAX_SOURCES {
            return;
        }
        let idle = self.sources.iter().filter(|(_, s)| s.recovering.is_none()).min_by_key(|(_, s)| s.heard).map(|(id, _)| *id);
        if let Some(id) = idle.or_else(|| self.sources.iter().min_by_key(|(_, s)| s.heard).map(|(id, _)| *id)) {
            self.sources.remove(&id);
        }
    }

    pub fn on_sample(&mut self, tag: Tag, sample: B) -> Step<B> {
        self.tick += 1;
        if tag.seq == u64::MAX {
            self.rejected += 1;
            return Step::Deliver(vec![]);
        }
        if !self.sources.contains_key(&tag.source) {
            // A source first heard now: what it sent before is not ours to recover (a late
            // joiner gets what comes next, as without recovery).
            self.make_room();
            self.sources.insert(tag.source, Source { next: tag.seq + 1, held: BTreeMap::new(), recovering: None, heard: self.tick, beats: 0 });
            return Step::Deliver(vec![sample]);
        }
        let Some(src) = self.sources.get_mut(&tag.source) else { return Step::Deliver(vec![]) };
        src.heard = self.tick;
        if tag.seq < src.next {
            return Step::Deliver(vec![]);
        }
        if !plausible(src.next, tag.seq) {
            self.rejected += 1;
            return Step::Deliver(vec![]);
        }
        if src.recovering.is_some() {
            src.held.entry(tag.seq).or_insert(sample);
            return Step::Hold;
        }
        if tag.seq == src.next {
            src.next += 1;
            return Step::Deliver(vec![sample]);
        }
        let from = src.next;
        src.held.insert(tag.seq, sample);
        src.recovering = Some(tag.seq - 1);
        Step::Recover { from, to: tag.seq - 1 }
    }

    /// A heartbeat: `last.seq` is the last sample `last.source` has sent. `Some((from, to))`
    /// when this subscriber has not seen all of them: ask for them, then call
    /// [`Reorder::recovered`]. Sources not heard yet are left alone (a late joiner starts with
    /// the next sample), as are sources already being recovered.
    pub fn on_heartbeat(&mut self, last: Tag) -> Option<(u64, u64)> {
        self.tick += 1;
        let src = self.sources.get_mut(&last.source)?;
        src.heard = self.tick;
        src.beats += 1;
        if src.recovering.is_some() || last.seq < src.next {
            return None;
        }
        if !plausible(src.next, last.seq) {
            self.rejected += 1;
            return None;
        }
        src.recovering = Some(last.seq);
        Some((src.next, last.seq))
    }

    /// Ends a recovery of `source` with what the publisher sent back (any order, possibly
    /// incomplete): returns the held samples that can now go, in sequence order; what is still
    /// missing of the range asked for is counted as lost and skipped. A gap past that range
    /// (a heartbeat's recovery, and then a later sample lost too) is not skipped: the second
    /// value is the next range to ask for, with the samples after it still held.
    pub fn recovered(&mut self, source: u64, replies: Vec<(u64, B)>) -> (Vec<B>, Option<(u64, u64)>) {
        let Some(src) = self.sources.get_mut(&source) else { return (vec![], None) };
        let Some(to) = src.recovering.take() else { return (vec![], None) };
        for (seq, b) in replies {
            if (src.next..=to).contains(&seq) {
                src.held.entry(seq).or_insert(b);
            }
        }
        let mut out = Vec::with_capacity(src.held.len());
        loop {
            let first = src.held.first_key_value().map(|(seq, _)| *seq);
            // Past the range asked for, what did not come back of it is lost.
            if first.is_none_or(|seq| seq > to) && src.next <= to {
                self.lost += to + 1 - src.next;
                src.next = to + 1;
            }
            let Some(seq) = first else { break };
            if seq > src.next {
                if seq > to {
                    let from = src.next;
                    src.recovering = Some(seq - 1);
                    return (out, Some((from, seq - 1)));
                }
                self.lost += seq - src.next;
            }
            src.next = seq + 1;
            out.extend(src.held.remove(&seq));
        }
        (out, None)
    }

    /// Heartbeats heard from `source` so far (0 for a source not known).
    pub fn beats(&self, source: u64) -> u64 {
        self.sources.get(&source).map_or(0, |s| s.beats)
    }

    /// Samples seen missing that the publisher could not send again.
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Samples and heartbeats dropped for an implausible sequence number.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }
}

/// The fuzz target of the recovery layer: `data` is a script of what the network could
/// send, read in steps of one byte and a 20-byte tag (a sample with that tag, a heartbeat,
/// or the publisher's replies to the recovery under way). Holds if nothing panics and no
/// more samples are delivered than arrived, whatever a peer sends.
pub fn fuzz_script(data: &[u8]) -> Result<(), String> {
    if data.is_empty() {
        return Err("empty script".into());
    }
    let mut r: Reorder<u64> = Reorder::default();
    let (mut arrived, mut delivered) = (0u64, 0u64);
    let mut pending: Option<(u64, u64, u64)> = None;
    for step in data.chunks(1 + TAG_LEN) {
        let Some((&op, raw)) = step.split_first() else { break };
        // Garbage attachments must decode to nothing; well-formed ones need the magic.
        let tag = Tag::decode(raw).or_else(|| (raw.len() == TAG_LEN).then(|| Tag::decode(&[MAGIC.as_slice(), &raw[4..]].concat())).flatten());
        let Some(tag) = tag else { continue };
        match op % 3 {
            0 => {
                arrived += 1;
                match r.on_sample(tag, tag.seq) {
                    Step::Deliver(v) => delivered += v.len() as u64,
                    Step::Hold => {}
                    Step::Recover { from, to } => pending = Some((tag.source, from, to)),
                }
            }
            1 => {
                if let Some((from, to)) = r.on_heartbeat(tag) {
                    pending = Some((tag.source, from, to));
                }
            }
            _ => {
                if let Some((source, from, to)) = pending.take() {
                    // The publisher answers with part of the range (and, hostile, more).
                    let replies: Vec<(u64, u64)> = (from..=to.min(from.saturating_add(64))).step_by(usize::from(op / 3 % 4) + 1).map(|s| (s, s)).collect();
                    arrived += replies.len() as u64;
                    let (v, next) = r.recovered(source, replies);
                    delivered += v.len() as u64;
                    pending = next.map(|(a, b)| (source, a, b));
                }
            }
        }
        // A broken invariant is a finding, as a panic is.
        assert!(delivered <= arrived, "the recovery layer delivered {delivered} samples of {arrived} that arrived");
    }
    // Outcomes other than "all delivered", told apart for the fuzzer.
    match (arrived, delivered, pending) {
        (0, _, _) => Err("no well-formed tag".into()),
        (_, _, Some(_)) => Err("a recovery still pending at the end".into()),
        (_, 0, _) => Err("nothing delivered".into()),
        (a, d, _) if d < a => Err("some samples held or lost".into()),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(seq: u64) -> Tag {
        Tag { source: 7, seq }
    }

    #[test]
    fn tags_round_trip_and_foreign_attachments_are_not_tags() {
        let tag = Tag { source: u64::MAX - 3, seq: 12_345 };
        assert_eq!(Tag::decode(&tag.encode()), Some(tag));
        assert_eq!(Tag::decode(b"hello"), None);
        let mut other = tag.encode();
        other[0] = b'X';
        assert_eq!(Tag::decode(&other), None);
        assert_eq!(Tag::decode(&tag.encode()[..TAG_LEN - 1]), None);
        // A history's first reply is not a sample's tag, nor the other way round.
        assert_eq!(Tag::decode_kept(&tag.encode_kept()), Some(tag));
        assert_eq!((Tag::decode(&tag.encode_kept()), Tag::decode_kept(&tag.encode())), (None, None));
    }

    #[test]
    fn in_order_samples_pass_and_duplicates_are_dropped() {
        let mut r = Reorder::default();
        assert_eq!(r.on_sample(t(5), "a"), Step::Deliver(vec!["a"]));
        assert_eq!(r.on_sample(t(6), "b"), Step::Deliver(vec!["b"]));
        assert_eq!(r.on_sample(t(6), "b again"), Step::Deliver(vec![]));
        assert_eq!(r.on_sample(t(2), "old"), Step::Deliver(vec![]));
        assert_eq!(r.lost(), 0);
    }

    #[test]
    fn a_gap_holds_newer_samples_until_the_missing_ones_come_back() {
        let mut r = Reorder::default();
        r.on_sample(t(1), 1);
        assert_eq!(r.on_sample(t(5), 5), Step::Recover { from: 2, to: 4 });
        assert_eq!(r.on_sample(t(6), 6), Step::Hold);
        // Replies arrive in any order, with a duplicate of a held one.
        assert_eq!(r.recovered(7, vec![(4, 4), (2, 2), (3, 3), (6, 60)]), (vec![2, 3, 4, 5, 6], None));
        assert_eq!(r.lost(), 0);
        assert_eq!(r.on_sample(t(7), 7), Step::Deliver(vec![7]));
    }

    #[test]
    fn what_the_publisher_no_longer_has_is_counted_lost_and_skipped() {
        let mut r = Reorder::default();
        r.on_sample(t(10), 10);
        assert_eq!(r.on_sample(t(20), 20), Step::Recover { from: 11, to: 19 });
        assert_eq!(r.recovered(7, vec![(18, 18), (19, 19)]), (vec![18, 19, 20], None));
        assert_eq!(r.lost(), 7);
        // A second gap starts a second recovery.
        assert_eq!(r.on_sample(t(23), 23), Step::Recover { from: 21, to: 22 });
        assert_eq!(r.recovered(7, vec![]), (vec![23], None));
        assert_eq!(r.lost(), 9);
    }

    #[test]
    fn a_heartbeat_ahead_of_what_arrived_recovers_the_tail_of_a_burst() {
        let mut r = Reorder::default();
        r.on_sample(t(1), 1);
        r.on_sample(t(2), 2);
        // In step, behind, or from a source never heard: nothing to do.
        assert_eq!(r.on_heartbeat(t(2)), None);
        assert_eq!(r.on_heartbeat(t(1)), None);
        assert_eq!(r.on_heartbeat(Tag { source: 9, seq: 50 }), None);
        // Samples 3-5 were lost and nothing came after them.
        assert_eq!(r.on_heartbeat(t(5)), Some((3, 5)));
        // One recovery at a time: a second heartbeat, and samples, wait for it.
        assert_eq!(r.on_heartbeat(t(6)), None);
        assert_eq!(r.on_sample(t(6), 6), Step::Hold);
        assert_eq!(r.recovered(7, vec![(5, 5), (3, 3), (4, 4)]), (vec![3, 4, 5, 6], None));
        assert_eq!(r.lost(), 0);
        assert_eq!(r.on_heartbeat(t(6)), None);
    }

    #[test]
    fn a_gap_past_a_heartbeats_range_is_asked_for_not_skipped() {
        let mut r = Reorder::default();
        r.on_sample(t(1), 1);
        assert_eq!(r.on_heartbeat(t(3)), Some((2, 3)));
        // While 2-3 are fetched, 4 is lost too and 5 arrives.
        assert_eq!(r.on_sample(t(5), 5), Step::Hold);
        assert_eq!(r.recovered(7, vec![(2, 2), (3, 3)]), (vec![2, 3], Some((4, 4))));
        assert_eq!(r.on_sample(t(6), 6), Step::Hold);
        assert_eq!(r.recovered(7, vec![(4, 4)]), (vec![4, 5, 6], None));
        assert_eq!(r.lost(), 0);
        // The same with part of the first range gone from the publisher: that part is lost,
        // the later gap still asked for.
        assert_eq!(r.on_heartbeat(t(9)), Some((7, 9)));
        r.on_sample(t(11), 11);
        assert_eq!(r.recovered(7, vec![(9, 9)]), (vec![9], Some((10, 10))));
        assert_eq!(r.lost(), 2);
        assert_eq!(r.recovered(7, vec![(10, 10)]), (vec![10, 11], None));
    }

    #[test]
    fn a_tail_the_publisher_no_longer_has_is_given_up_once() {
        let mut r = Reorder::default();
        r.on_sample(t(1), 1);
        assert_eq!(r.on_heartbeat(t(4)), Some((2, 4)));
        assert_eq!(r.recovered(7, vec![(2, 2)]), (vec![2], None));
        assert_eq!(r.lost(), 2);
        // Counted once: the next heartbeat finds the subscriber in step.
        assert_eq!(r.on_heartbeat(t(4)), None);
        assert_eq!(r.on_sample(t(5), 5), Step::Deliver(vec![5]));
        // A reply outside the range asked for is not taken.
        assert_eq!(r.on_heartbeat(t(6)), Some((6, 6)));
        assert_eq!(r.recovered(7, vec![(6, 6), (7, 7)]), (vec![6], None));
        assert_eq!(r.on_sample(t(7), 7), Step::Deliver(vec![7]));
    }

    #[test]
    fn sources_are_ordered_independently() {
        let mut r = Reorder::default();
        r.on_sample(t(1), "a1");
        r.on_sample(Tag { source: 8, seq: 100 }, "b100");
        assert_eq!(r.on_sample(t(3), "a3"), Step::Recover { from: 2, to: 2 });
        assert_eq!(r.on_sample(Tag { source: 8, seq: 101 }, "b101"), Step::Deliver(vec!["b101"]));
    }

    #[test]
    fn hostile_sequence_numbers_are_rejected_and_do_not_silence_the_publisher() {
        let mut r = Reorder::default();
        r.on_sample(t(1), 1);
        // A tag at u64::MAX, a forged heartbeat at u64::MAX, and a jump far ahead: dropped,
        // counted, no recovery asked for, nothing overflows.
        assert_eq!(r.on_sample(t(u64::MAX), 0), Step::Deliver(vec![]));
        assert_eq!(r.on_heartbeat(t(u64::MAX)), None);
        assert_eq!(r.on_heartbeat(t(2 + MAX_GAP)), None);
        assert_eq!(r.on_sample(t(1_000_000_000), 0), Step::Deliver(vec![]));
        assert_eq!(r.rejected(), 4);
        // The real publisher goes on as if nothing happened.
        assert_eq!(r.on_sample(t(2), 2), Step::Deliver(vec![2]));
        assert_eq!(r.on_heartbeat(t(4)), Some((3, 4)));
        assert_eq!(r.recovered(7, vec![(3, 3), (4, 4)]), (vec![3, 4], None));
        assert_eq!((r.lost(), r.rejected()), (0, 4));
        // The largest plausible jump is still recovered.
        assert_eq!(r.on_sample(t(4 + MAX_GAP), 9), Step::Recover { from: 5, to: 3 + MAX_GAP });
        assert_eq!(r.recovered(7, vec![]), (vec![9], None));
        assert_eq!(r.lost(), MAX_GAP - 1);
        // A new source announcing itself at u64::MAX - 1 cannot overflow either.
        assert_eq!(r.on_sample(Tag { source: 3, seq: u64::MAX - 1 }, 5), Step::Deliver(vec![5]));
        assert_eq!(r.on_sample(Tag { source: 3, seq: u64::MAX }, 6), Step::Deliver(vec![]));
        assert_eq!(r.on_heartbeat(Tag { source: 3, seq: u64::MAX }), None);
    }

    #[test]
    fn sources_are_bounded_and_the_least_recently_heard_is_forgotten() {
        let mut r = Reorder::default();
        r.on_sample(t(1), 1);
        for id in 100..100 + MAX_SOURCES as u64 {
            r.on_sample(Tag { source: id, seq: 0 }, 0);
            // The real source keeps talking, so the invented ones are the ones forgotten.
            if id % 16 == 0 {
                r.on_heartbeat(t(1));
            }
        }
        assert_eq!(r.sources.len(), MAX_SOURCES);
        assert!(r.sources.contains_key(&7) && !r.sources.contains_key(&100));
        assert_eq!(r.on_sample(t(2), 2), Step::Deliver(vec![2]));
    }

    #[test]
    fn history_is_bounded_in_samples_and_bytes() {
        let mut h = History::new(3, 1_000);
        for s in 1..=5 {
            h.push(s, s, 10);
        }
        assert_eq!(h.range(0, 99), vec![(3, 3), (4, 4), (5, 5)]);
        assert_eq!(h.oldest(), Some(3));
        assert_eq!(History::<u8>::new(3, 10).oldest(), None);
        assert_eq!(h.range(4, 4), vec![(4, 4)]);
        let mut h = History::new(100, 25);
        for s in 1..=5 {
            h.push(s, s, 10);
        }
        assert_eq!(h.range(0, 99), vec![(4, 4), (5, 5)]);
        // One sample larger than the byte bound is still kept.
        h.push(6, 6, 400);
        assert_eq!(h.range(0, 99), vec![(6, 6)]);
    }
}
