//! Asking a command publisher's history for a gap (see [`crate::recovery`]): one ask at a
//! time, for as long as the publisher shows signs of life.

use crate::integrity::seal_of;
use crate::recovery::Tag;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use zenoh::query::ConsolidationMode;
use zenoh::Wait;

/// How long one ask waits without a reply or a newer sample before it is asked again, and
/// how long a gap is asked for once its publisher's heartbeats have stopped too.
const RECOVERY_IDLE: Duration = Duration::from_secs(10);

/// The longest one ask, or a whole recovery, may run while replies, newer samples or
/// heartbeats keep coming.
const RECOVERY_ASK: Duration = Duration::from_secs(300);

/// One gap to ask a publisher's history for.
pub(crate) struct Ask<'a> {
    /// The history's key.
    pub key: &'a str,
    /// The topic's key, which the replies' CRCs cover.
    pub topic_key: &'a str,
    pub from: u64,
    pub to: u64,
    pub max_bytes: usize,
}

/// Asks a publisher's history for `from..=to` until it has every sample the history still
/// holds of that range. A reachable publisher on a good link answers within milliseconds.
/// After a link comes back, its queryable may be routed a moment after its samples (an empty
/// answer comes at once: asked again). Over a slow, lossy link an answer of keyframes takes
/// as long as its megabytes need, and a link torn down in the middle of it loses the rest:
/// so an ask runs while replies keep coming, or newer samples held behind the gap (`held`
/// counts them: on a slow link the answer queues behind them), and what did not arrive of
/// what the history holds (its first reply says from where) is asked for again. An ask that
/// went out over a link torn down meanwhile is never answered: after [`RECOVERY_IDLE`] of
/// silence it is asked again while the publisher's heartbeats (`beats` counts them) say it is
/// there, and the gap is given up once they have stopped too.
pub(crate) fn fetch_history(session: &zenoh::Session, ask: &Ask, held: &AtomicU64, beats: &dyn Fn() -> u64) -> Vec<(u64, Vec<u8>)> {
    let (from, to) = (ask.from, ask.to);
    let mut got = std::collections::BTreeMap::new();
    let mut held_from: Option<u64> = None;
    let now = std::time::Instant::now;
    let (started, mut heard, mut beat_at) = (now(), now(), now());
    let (mut held_seen, mut beats_seen) = (held.load(Ordering::Relaxed), beats());
    let mut link_busy = |heard: &mut std::time::Instant| {
        let n = held.load(Ordering::Relaxed);
        if n != held_seen {
            held_seen = n;
            *heard = now();
        }
    };
    let (mut lo, mut hi) = (from, to);
    loop {
        let selector = format!("{}?from={lo};to={hi}", ask.key);
        if let Ok(replies) = session.get(&selector).consolidation(ConsolidationMode::None).timeout(RECOVERY_ASK).wait() {
            // Until every answer is in (the channel closes), or this ask falls silent.
            loop {
                let wait = RECOVERY_IDLE.saturating_sub(heard.elapsed()).min(Duration::from_secs(1));
                let reply = match replies.recv_timeout(wait) {
                    Ok(Some(reply)) => reply,
                    Ok(None) => {
                        link_busy(&mut heard);
                        if heard.elapsed() >= RECOVERY_IDLE {
                            break;
                        }
                        continue;
                    }
                    Err(_) => break,
                };
                let Ok(sample) = reply.result() else { continue };
                // Only samples count as progress: a peer answering with nothing but this
                // first reply cannot keep the gap open.
                if let Some(held) = sample.attachment().and_then(|a| Tag::decode_kept(&a.to_bytes())) {
                    held_from = Some(held.seq);
                } else {
                    let (seal, payload) = (seal_of(sample), sample.payload().to_bytes());
                    // A corrupt reply is no progress: it is asked for again.
                    if let Some(tag) =
                        seal.tag.filter(|t| (from..=to).contains(&t.seq) && payload.len() <= ask.max_bytes && seal.intact(ask.topic_key, &payload))
                    {
                        got.entry(tag.seq).or_insert_with(|| payload.into_owned());
                        heard = now();
                    }
                }
            }
        }
        // What the history still holds of the range and did not arrive.
        let first = held_from.map_or(from, |h| h.max(from));
        let mut missing = (first..=to).filter(|s| !got.contains_key(s));
        let Some(next) = missing.next() else { break };
        link_busy(&mut heard);
        let b = beats();
        if b != beats_seen {
            (beats_seen, beat_at) = (b, now());
        }
        let silent = heard.elapsed() >= RECOVERY_IDLE && beat_at.elapsed() >= RECOVERY_IDLE;
        // Signs of life alone never keep a gap open longer than one ask may run.
        if silent || started.elapsed() >= RECOVERY_ASK {
            break;
        }
        (lo, hi) = (next, missing.next_back().unwrap_or(next));
        std::thread::sleep(Duration::from_millis(200));
    }
    got.into_iter().collect()
}
