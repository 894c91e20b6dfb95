//! A site's history on the broker: a gateway sends its runs and events in signed batches on
//! `ddr/<site>/<robot>/history`, and the fleet, once it has committed a batch, acknowledges it,
//! signed too, on `ddr/<site>/<robot>/history-ack`. Both are signed with the site's key, as
//! commands and answers are, each under a domain of its own: a forged batch puts nothing in the
//! fleet's database, and a forged or replayed acknowledgement removes nothing from a gateway's
//! outbox.
//!
//! Pure: [`Outbox`] decides when a batch goes (again) and what an acknowledgement removes; the
//! task in [`super::outbox`] carries out what it says.

use super::command::{seal, unseal, Rejected, SiteKey};
use crate::history::outbox::{Pending, SentEvent, SentRun};
use serde::{Deserialize, Serialize};
use shared::Backoff;
use std::collections::HashSet;
use std::time::Duration;

const BATCH: &str = "ddr-site-history v1";
const ACK: &str = "ddr-site-history-ack v1";

/// A batch of records from one gateway's file.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Batch {
    /// The file's origin: ids are unique within it.
    pub origin: String,
    /// Names this sending of the batch; its acknowledgement must name it too.
    pub nonce: String,
    pub runs: Vec<SentRun>,
    pub events: Vec<SentEvent>,
}

/// A batch as it travels: its JSON as written, and the signature of the robot's name and it.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct SealedBatch {
    pub batch: String,
    pub signature: String,
}

/// The fleet's word that a batch is in its database.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct Ack {
    pub origin: String,
    pub nonce: String,
    pub runs: Vec<i64>,
    pub events: Vec<i64>,
}

/// An acknowledgement as it travels.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct SealedAck {
    pub ack: String,
    pub signature: String,
}

/// The longest batch payload read; a gateway sends at most [`MAX_BATCH_BYTES`] of records.
pub const MAX_BATCH_LEN: usize = crate::mqtt::MAX_PACKET_SIZE - 1024;

/// About how many bytes of records a gateway puts in one batch.
pub const MAX_BATCH_BYTES: usize = 40 * 1024;

/// The most records in one batch.
pub const MAX_BATCH_RECORDS: usize = 256;

/// The longest acknowledgement read.
const MAX_ACK_LEN: usize = 16 * 1024;

impl Batch {
    /// The batch of `robot`, signed with `key`.
    pub fn seal(&self, robot: &str, key: &SiteKey) -> SealedBatch {
        // Plain data: it always encodes.
        let batch = serde_json::to_string(self).unwrap_or_default();
        SealedBatch {
            signature: seal(key, BATCH, robot, &batch),
            batch,
        }
    }

    /// The acknowledgement of every record in the batch.
    pub fn ack(&self) -> Ack {
        Ack {
            origin: self.origin.clone(),
            nonce: self.nonce.clone(),
            runs: self.runs.iter().map(|r| r.id).collect(),
            events: self.events.iter().map(|e| e.id).collect(),
        }
    }
}

/// The batch in `payload`, if `robot` signed it with `key`.
pub fn open_batch(payload: &[u8], robot: &str, key: &SiteKey) -> Result<Batch, Rejected> {
    if payload.len() > MAX_BATCH_LEN {
        return Err(Rejected::TooLong(payload.len()));
    }
    let sealed: SealedBatch =
        serde_json::from_slice(payload).map_err(|e| Rejected::Malformed(e.to_string()))?;
    unseal(key, BATCH, robot, &sealed.batch, &sealed.signature)
}

impl Ack {
    /// The acknowledgement for `robot`, signed with `key`.
    pub fn seal(&self, robot: &str, key: &SiteKey) -> SealedAck {
        let ack = serde_json::to_string(self).unwrap_or_default();
        SealedAck {
            signature: seal(key, ACK, robot, &ack),
            ack,
        }
    }
}

/// The acknowledgement in `payload`, if it was signed for `robot` with `key`.
pub fn open_ack(payload: &[u8], robot: &str, key: &SiteKey) -> Result<Ack, Rejected> {
    if payload.len() > MAX_ACK_LEN {
        return Err(Rejected::TooLong(payload.len()));
    }
    let sealed: SealedAck =
        serde_json::from_slice(payload).map_err(|e| Rejected::Malformed(e.to_string()))?;
    unseal(key, ACK, robot, &sealed.ack, &sealed.signature)
}

/// The longest text of a record that cannot otherwise fit in a batch, in bytes.
const SHORTENED: usize = 1024;

/// `pending` made to fit in one batch of `robot` once sealed (at most [`MAX_BATCH_LEN`]
/// bytes, escaping and all): its second half left for later, again and again, and a single
/// record too big alone shortened (its text cut, a run's path and map left out) rather than
/// never sent. Pure.
pub fn fit(mut pending: Pending, origin: &str, robot: &str, key: &SiteKey) -> Pending {
    loop {
        let candidate = Batch {
            origin: origin.to_owned(),
            // A nonce's length: the size does not depend on its value.
            nonce: "0".repeat(24),
            runs: pending.runs.clone(),
            events: pending.events.clone(),
        };
        let size = serde_json::to_vec(&candidate.seal(robot, key)).map_or(usize::MAX, |j| j.len());
        if size <= MAX_BATCH_LEN {
            return pending;
        }
        let records = pending.runs.len() + pending.events.len();
        if records > 1 {
            let keep = records / 2;
            pending
                .events
                .truncate(keep.saturating_sub(pending.runs.len()));
            pending.runs.truncate(keep);
            continue;
        }
        let shortened = |text: &mut String| {
            let mut end = SHORTENED.min(text.len());
            while !text.is_char_boundary(end) {
                end -= 1;
            }
            text.truncate(end);
        };
        for event in &mut pending.events {
            shortened(&mut event.text);
        }
        for run in &mut pending.runs {
            run.path.clear();
            run.map = None;
            shortened(&mut run.started_by);
            if let Some(reason) = &mut run.reason {
                shortened(reason);
            }
        }
        return pending;
    }
}

/// How long the first wait for an acknowledgement is; each batch sent again without one waits
/// twice as long, up to [`ACK_WAIT_MAX`].
pub const ACK_WAIT_MIN: Duration = Duration::from_secs(2);
pub const ACK_WAIT_MAX: Duration = Duration::from_secs(60);

/// The batch waiting for its acknowledgement.
#[derive(Debug, Clone, PartialEq)]
struct InFlight {
    nonce: String,
    runs: HashSet<i64>,
    events: HashSet<i64>,
    /// When it goes again without an acknowledgement (time since the outbox began).
    again_at: Duration,
}

/// The records an acknowledgement removes from the outbox.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Acked {
    pub runs: Vec<i64>,
    pub events: Vec<i64>,
}

/// The outbox's decisions. One batch at a time: the next goes when the one sent is
/// acknowledged, or, unacknowledged, again (read anew, with a new nonce) after a wait that
/// backs off; only an acknowledgement of the batch in flight, by its nonce and origin, removes
/// anything, and only what that batch held.
#[derive(Debug)]
pub struct Outbox {
    origin: String,
    in_flight: Option<InFlight>,
    backoff: Backoff,
}

impl Outbox {
    pub fn new(origin: &str) -> Outbox {
        Outbox {
            origin: origin.to_owned(),
            in_flight: None,
            backoff: Backoff::new(ACK_WAIT_MIN, ACK_WAIT_MAX),
        }
    }

    /// Whether a batch may go at `now`: none is waiting for its acknowledgement, or the wait
    /// for it is over.
    pub fn may_send(&self, now: Duration) -> bool {
        self.in_flight.as_ref().is_none_or(|f| now >= f.again_at)
    }

    /// When [`Outbox::may_send`] turns true by itself, if it is false.
    pub fn wake_at(&self) -> Option<Duration> {
        self.in_flight.as_ref().map(|f| f.again_at)
    }

    /// The batch to send of `pending`, under `nonce` (random, fresh for each sending), now;
    /// `jitter` (a random fraction) spreads the waits of gateways cut off together.
    pub fn send(&mut self, pending: Pending, nonce: String, now: Duration, jitter: f64) -> Batch {
        let wait = self.backoff.next_wait(jitter);
        self.in_flight = Some(InFlight {
            nonce: nonce.clone(),
            runs: pending.runs.iter().map(|r| r.id).collect(),
            events: pending.events.iter().map(|e| e.id).collect(),
            again_at: now + wait,
        });
        Batch {
            origin: self.origin.clone(),
            nonce,
            runs: pending.runs,
            events: pending.events,
        }
    }

    /// The connection came back: the batch in flight may have been lost with it, so the next
    /// goes at once (the backoff stays where it is).
    pub fn reconnected(&mut self) {
        self.in_flight = None;
    }

    /// What `ack` removes: the records of the batch in flight that it names, when it names
    /// that batch; nothing otherwise (a late, replayed or made-up acknowledgement).
    pub fn acked(&mut self, ack: &Ack) -> Option<Acked> {
        let ours = self
            .in_flight
            .as_ref()
            .is_some_and(|f| f.nonce == ack.nonce && ack.origin == self.origin);
        if !ours {
            return None;
        }
        let flight = self.in_flight.take()?;
        self.backoff.reset();
        Some(Acked {
            runs: ack
                .runs
                .iter()
                .copied()
                .filter(|id| flight.runs.contains(id))
                .collect(),
            events: ack
                .events
                .iter()
                .copied()
                .filter(|id| flight.events.contains(id))
                .collect(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const KEY: &[u8] = b"0123456789abcdef0123456789abcdef-site";

    fn key() -> SiteKey {
        SiteKey::new(KEY).unwrap()
    }

    fn event(id: i64) -> SentEvent {
        SentEvent {
            id,
            wall_ms: 1_800_000_000_000 + id,
            wall_offset: 3600,
            gateway_ms: id,
            warning: false,
            text: format!("event {id}"),
            run: None,
        }
    }

    fn pending(ids: &[i64]) -> Pending {
        Pending {
            runs: Vec::new(),
            events: ids.iter().copied().map(event).collect(),
        }
    }

    const S: Duration = Duration::from_secs(1);

    #[test]
    fn a_batch_goes_again_with_backoff_until_acknowledged() {
        let mut outbox = Outbox::new("o1");
        assert!(outbox.may_send(Duration::ZERO));
        let first = outbox.send(pending(&[1, 2]), "n1".into(), Duration::ZERO, 1.0);
        assert!(!outbox.may_send(S));
        assert_eq!(outbox.wake_at(), Some(2 * S));
        assert!(outbox.may_send(2 * S));
        // No acknowledgement: the same records again, under a new nonce, after longer.
        let again = outbox.send(pending(&[1, 2]), "n2".into(), 2 * S, 1.0);
        assert_eq!(outbox.wake_at(), Some(6 * S));
        // The first sending's acknowledgement is late: it removes nothing.
        assert_eq!(outbox.acked(&first.ack()), None);
        let acked = outbox.acked(&again.ack()).expect("the batch in flight");
        assert_eq!(acked.events, [1, 2]);
        // Acknowledged: the next goes at once, and the backoff starts over.
        assert!(outbox.may_send(6 * S));
        outbox.send(pending(&[3]), "n3".into(), 6 * S, 1.0);
        assert_eq!(outbox.wake_at(), Some(8 * S));
        outbox.reconnected();
        assert!(outbox.may_send(6 * S));
    }

    #[test]
    fn a_batch_too_big_once_sealed_is_halved_and_a_record_too_big_alone_shortened() {
        let quotes = |id: i64, n: usize| SentEvent {
            text: "\"".repeat(n),
            ..event(id)
        };
        // Quotes are escaped twice (in the batch's JSON, then in the sealed one's).
        let big = Pending {
            runs: Vec::new(),
            events: (1..=100).map(|id| quotes(id, 400)).collect(),
        };
        let fitted = fit(big, "o1", "kitchen", &key());
        assert!(!fitted.events.is_empty() && fitted.events.len() < 100);
        assert_eq!(fitted.events[0].id, 1, "the oldest first");
        let sealed = Batch {
            origin: "o1".into(),
            nonce: "n".repeat(24),
            runs: Vec::new(),
            events: fitted.events,
        }
        .seal("kitchen", &key());
        assert!(serde_json::to_vec(&sealed).unwrap().len() <= MAX_BATCH_LEN);
        let alone = fit(pending_of(quotes(7, 60_000)), "o1", "kitchen", &key());
        assert_eq!(alone.events[0].text.len(), SHORTENED);
        let small = pending(&[1, 2, 3]);
        assert_eq!(fit(small.clone(), "o1", "kitchen", &key()), small);
    }

    fn pending_of(event: SentEvent) -> Pending {
        Pending {
            runs: Vec::new(),
            events: vec![event],
        }
    }

    #[test]
    fn attack_an_acknowledgement_removes_only_what_its_batch_held() {
        let mut outbox = Outbox::new("o1");
        let batch = outbox.send(pending(&[1, 2]), "n1".into(), Duration::ZERO, 0.0);
        let mut greedy = batch.ack();
        greedy.events.extend([3, 4]);
        greedy.runs.push(7);
        let acked = outbox.acked(&greedy).unwrap();
        assert_eq!(acked.events, [1, 2]);
        assert!(acked.runs.is_empty());
        // Another file's acknowledgement with the right nonce removes nothing.
        let mut outbox = Outbox::new("o1");
        let batch = outbox.send(pending(&[1]), "n1".into(), Duration::ZERO, 0.0);
        let mut elsewhere = batch.ack();
        elsewhere.origin = "o2".into();
        assert_eq!(outbox.acked(&elsewhere), None);
        assert!(outbox.acked(&batch.ack()).is_some());
        // Nothing in flight: nothing to acknowledge.
        assert_eq!(outbox.acked(&batch.ack()), None);
    }

    #[test]
    fn attack_a_forged_or_misdirected_acknowledgement_or_batch_is_refused() {
        let batch = Batch {
            origin: "o1".into(),
            nonce: "n1".into(),
            runs: Vec::new(),
            events: vec![event(1)],
        };
        let sealed = serde_json::to_vec(&batch.seal("kitchen", &key())).unwrap();
        assert_eq!(open_batch(&sealed, "kitchen", &key()), Ok(batch.clone()));
        assert_eq!(
            open_batch(&sealed, "hall", &key()),
            Err(Rejected::BadSignature)
        );
        let ack = serde_json::to_vec(&batch.ack().seal("kitchen", &key())).unwrap();
        assert_eq!(open_ack(&ack, "kitchen", &key()), Ok(batch.ack()));
        assert_eq!(open_ack(&ack, "hall", &key()), Err(Rejected::BadSignature));
        let other = SiteKey::new(b"another key of at least thirty-two bytes").unwrap();
        let forged = serde_json::to_vec(&batch.ack().seal("kitchen", &other)).unwrap();
        assert_eq!(
            open_ack(&forged, "kitchen", &key()),
            Err(Rejected::BadSignature)
        );
        // A batch's signature does not pass for an acknowledgement's, nor the other way.
        let as_ack = SealedAck {
            ack: serde_json::to_string(&batch.ack()).unwrap(),
            signature: seal(
                &key(),
                BATCH,
                "kitchen",
                &serde_json::to_string(&batch.ack()).unwrap(),
            ),
        };
        assert_eq!(
            open_ack(&serde_json::to_vec(&as_ack).unwrap(), "kitchen", &key()),
            Err(Rejected::BadSignature)
        );
        assert!(matches!(
            open_ack(b"{}", "kitchen", &key()),
            Err(Rejected::Malformed(_))
        ));
        assert!(matches!(
            open_batch(&vec![b' '; MAX_BATCH_LEN + 1], "kitchen", &key()),
            Err(Rejected::TooLong(_))
        ));
    }
}
