//! START and STOP across the site's broker, trusted by no broker: a command names one robot,
//! the user it is for, a request id and the time it was made, and carries an HMAC-SHA256 of
//! all of it with the site's key. A gateway obeys only a command whose signature is good, for
//! itself, made within a few seconds of its own clock, with a request id it has not seen; so
//! whoever may publish on the broker, or replay what they saw there, cannot move a robot.
//!
//! Pure: the [`Verifier`] is given the time, and remembers request ids only as long as a
//! replay of them would still be on time.

use ring::hmac;
use serde::{Deserialize, Serialize};
use shared::api::ErrorCode;
use shared::state::Refusal;
use std::collections::{HashSet, VecDeque};

/// The two commands there are (R-NoManual).
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Order {
    Start,
    Stop,
}

/// A command for one robot, before its signature.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct SiteCommand {
    pub robot: String,
    pub order: Order,
    /// Who asked (the fleet has checked that they may).
    pub user: String,
    /// Unique per command: a command is obeyed once.
    pub request: String,
    /// When it was made, wall-clock milliseconds since the Unix epoch.
    pub at_ms: u64,
}

/// A command with its signature, as it travels.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct Signed {
    #[serde(flatten)]
    pub command: SiteCommand,
    /// HMAC-SHA256 of [`SiteCommand::signed_text`] with the site's key, in hex.
    pub signature: String,
}

/// The longest command payload read; a real one is about 250 bytes.
pub const MAX_COMMAND_LEN: usize = 1024;

/// How many request ids are remembered at most; beyond, the oldest go first. Only holders of
/// the key can add one, so this bounds a fleet gone mad, not an attacker.
const MAX_SEEN: usize = 10_000;

impl SiteCommand {
    /// What the signature covers: every field, in a fixed order, one a line, under a version.
    fn signed_text(&self) -> String {
        let order = match self.order {
            Order::Start => "start",
            Order::Stop => "stop",
        };
        format!(
            "ddr-site-command v1\n{}\n{order}\n{}\n{}\n{}",
            self.robot, self.user, self.request, self.at_ms
        )
    }

    /// The command signed with `key`.
    pub fn sign(self, key: &SiteKey) -> Signed {
        let tag = hmac::sign(&key.0, self.signed_text().as_bytes());
        Signed {
            signature: crate::hex::encode(tag.as_ref()),
            command: self,
        }
    }
}

/// What a gateway answers to a command it obeyed or refused by its own rules.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct Answer {
    pub request: String,
    pub order: Order,
    pub accepted: bool,
    /// Why not, in words (every condition that refused a START).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// Why not, as the REST API would say it (`already_running`, `refused`, ...).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<ErrorCode>,
    /// Every condition that refused a START.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub refusals: Vec<Refusal>,
}

/// An answer as it travels: the answer's JSON as the gateway wrote it, and an HMAC-SHA256 of the
/// robot's name and that text with the site's key. The fleet shows a user only what the robot
/// said: an answer made up by whoever may publish on the broker fails the check. The text is
/// signed as sent, so no reader has to write it back byte for byte to check it.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct SignedAnswer {
    pub answer: String,
    pub signature: String,
}

/// The domain of an answer's signature.
const ANSWER: &str = "ddr-site-answer v1";

impl Answer {
    /// The answer of `robot`, signed with `key`.
    pub fn sign(&self, robot: &str, key: &SiteKey) -> SignedAnswer {
        // An answer is plain data: it always encodes.
        let answer = serde_json::to_string(self).unwrap_or_default();
        SignedAnswer {
            signature: seal(key, ANSWER, robot, &answer),
            answer,
        }
    }
}

impl SignedAnswer {
    /// The answer inside, if `robot` signed it with the site's `key`.
    pub fn open(&self, robot: &str, key: &SiteKey) -> Result<Answer, Rejected> {
        unseal(key, ANSWER, robot, &self.answer, &self.signature)
    }
}

/// The signature, in hex, of `json` about `robot` under `domain` (what kind of message it is, so
/// that no signed message passes for another kind) with the site's key.
pub(crate) fn seal(key: &SiteKey, domain: &str, robot: &str, json: &str) -> String {
    let text = format!("{domain}\n{robot}\n{json}");
    crate::hex::encode(hmac::sign(&key.0, text.as_bytes()).as_ref())
}

/// What `json` says, if `signature` is [`seal`]'s for it.
pub(crate) fn unseal<T: serde::de::DeserializeOwned>(
    key: &SiteKey,
    domain: &str,
    robot: &str,
    json: &str,
    signature: &str,
) -> Result<T, Rejected> {
    let tag = crate::hex::decode(signature).ok_or(Rejected::BadSignature)?;
    let text = format!("{domain}\n{robot}\n{json}");
    hmac::verify(&key.0, text.as_bytes(), &tag).map_err(|_| Rejected::BadSignature)?;
    serde_json::from_str(json).map_err(|e| Rejected::Malformed(e.to_string()))
}

/// The site's key.
pub struct SiteKey(hmac::Key);

/// The shortest key accepted, in bytes.
pub const MIN_KEY: usize = 32;

impl SiteKey {
    /// A key from its bytes; `None` when shorter than [`MIN_KEY`].
    pub fn new(bytes: &[u8]) -> Option<SiteKey> {
        (bytes.len() >= MIN_KEY).then(|| SiteKey(hmac::Key::new(hmac::HMAC_SHA256, bytes)))
    }
}

/// Why a command was not obeyed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Rejected {
    #[error("a command of {0} bytes is too long")]
    TooLong(usize),
    #[error("not a command: {0}")]
    Malformed(String),
    #[error("the signature is not the site's")]
    BadSignature,
    #[error("the command is for robot {0:?}")]
    OtherRobot(String),
    #[error("the command was made {0} ms from now, outside the window")]
    OutOfTime(i64),
    #[error("request {0:?} was obeyed already")]
    Replayed(String),
}

/// Checks the commands for one robot.
pub struct Verifier {
    key: SiteKey,
    robot: String,
    window_ms: u64,
    /// The request ids taken, oldest first, with the time after which a replay would be late
    /// anyway.
    seen: VecDeque<(u64, String)>,
    ids: HashSet<String>,
}

impl Verifier {
    pub fn new(key: SiteKey, robot: &str, window_ms: u64) -> Verifier {
        Verifier {
            key,
            robot: robot.to_owned(),
            window_ms,
            seen: VecDeque::new(),
            ids: HashSet::new(),
        }
    }

    /// The command in `payload` if this robot may obey it at `now_ms` (wall clock); it is then
    /// remembered, so the same request is refused ever after.
    pub fn verify(&mut self, payload: &[u8], now_ms: u64) -> Result<SiteCommand, Rejected> {
        if payload.len() > MAX_COMMAND_LEN {
            return Err(Rejected::TooLong(payload.len()));
        }
        let signed: Signed =
            serde_json::from_slice(payload).map_err(|e| Rejected::Malformed(e.to_string()))?;
        let tag = crate::hex::decode(&signed.signature).ok_or(Rejected::BadSignature)?;
        let text = signed.command.signed_text();
        hmac::verify(&self.key.0, text.as_bytes(), &tag).map_err(|_| Rejected::BadSignature)?;
        let command = signed.command;
        if command.robot != self.robot {
            return Err(Rejected::OtherRobot(command.robot));
        }
        let offset = i64::try_from(command.at_ms)
            .unwrap_or(i64::MAX)
            .saturating_sub(i64::try_from(now_ms).unwrap_or(i64::MAX));
        if offset.unsigned_abs() > self.window_ms {
            return Err(Rejected::OutOfTime(offset));
        }
        self.forget_before(now_ms);
        if self.ids.contains(&command.request) {
            return Err(Rejected::Replayed(command.request));
        }
        if self.seen.len() >= MAX_SEEN {
            if let Some((_, oldest)) = self.seen.pop_front() {
                self.ids.remove(&oldest);
            }
        }
        let late_after = command.at_ms.saturating_add(self.window_ms);
        self.seen.push_back((late_after, command.request.clone()));
        self.ids.insert(command.request.clone());
        Ok(command)
    }

    /// Forgets the ids whose replays would be out of time by `now_ms`.
    fn forget_before(&mut self, now_ms: u64) {
        while self.seen.front().is_some_and(|(late, _)| *late < now_ms) {
            if let Some((_, id)) = self.seen.pop_front() {
                self.ids.remove(&id);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const KEY: &[u8] = b"0123456789abcdef0123456789abcdef-site";
    const NOW: u64 = 1_800_000_000_000;

    fn command(robot: &str, request: &str, at_ms: u64) -> SiteCommand {
        SiteCommand {
            robot: robot.into(),
            order: Order::Start,
            user: "olga".into(),
            request: request.into(),
            at_ms,
        }
    }

    fn payload(signed: &Signed) -> Vec<u8> {
        serde_json::to_vec(signed).unwrap()
    }

    fn verifier() -> Verifier {
        Verifier::new(SiteKey::new(KEY).unwrap(), "kitchen", 5_000)
    }

    #[test]
    fn attack_a_command_signed_with_the_site_key_is_obeyed_once_and_a_replay_never() {
        let mut v = verifier();
        let signed = command("kitchen", "r1", NOW).sign(&SiteKey::new(KEY).unwrap());
        assert_eq!(v.verify(&payload(&signed), NOW + 10).unwrap().user, "olga");
        assert_eq!(
            v.verify(&payload(&signed), NOW + 20),
            Err(Rejected::Replayed("r1".into()))
        );
        // Still refused once the id is forgotten: by then the command is out of time.
        assert!(matches!(
            v.verify(&payload(&signed), NOW + 6_000),
            Err(Rejected::OutOfTime(_))
        ));
    }

    #[test]
    fn attack_a_forged_or_altered_command_is_refused() {
        let mut v = verifier();
        let other = SiteKey::new(b"another key of at least thirty-two bytes").unwrap();
        let forged = command("kitchen", "r1", NOW).sign(&other);
        assert_eq!(
            v.verify(&payload(&forged), NOW),
            Err(Rejected::BadSignature)
        );
        let mut altered = command("kitchen", "r2", NOW).sign(&SiteKey::new(KEY).unwrap());
        altered.command.user = "mallory".into();
        assert_eq!(
            v.verify(&payload(&altered), NOW),
            Err(Rejected::BadSignature)
        );
        let mut bare = altered.clone();
        bare.signature = "not hex".into();
        assert_eq!(v.verify(&payload(&bare), NOW), Err(Rejected::BadSignature));
        for junk in [&b""[..], b"{}", b"start", br#"{"robot":"kitchen"}"#] {
            assert!(
                matches!(v.verify(junk, NOW), Err(Rejected::Malformed(_))),
                "{junk:?}"
            );
        }
        let long = vec![b' '; MAX_COMMAND_LEN + 1];
        assert_eq!(
            v.verify(&long, NOW),
            Err(Rejected::TooLong(MAX_COMMAND_LEN + 1))
        );
    }

    #[test]
    fn attack_a_stale_a_future_or_another_robots_command_is_refused() {
        let mut v = verifier();
        let key = SiteKey::new(KEY).unwrap();
        let stale = command("kitchen", "r1", NOW - 5_001).sign(&key);
        assert_eq!(
            v.verify(&payload(&stale), NOW),
            Err(Rejected::OutOfTime(-5_001))
        );
        let future = command("kitchen", "r2", NOW + 5_001).sign(&key);
        assert_eq!(
            v.verify(&payload(&future), NOW),
            Err(Rejected::OutOfTime(5_001))
        );
        let elsewhere = command("hall", "r3", NOW).sign(&key);
        assert_eq!(
            v.verify(&payload(&elsewhere), NOW),
            Err(Rejected::OtherRobot("hall".into()))
        );
        // Refusals take nothing: the same ids, right, are obeyed.
        let good = command("kitchen", "r1", NOW).sign(&key);
        assert!(v.verify(&payload(&good), NOW).is_ok());
    }

    #[test]
    fn attack_an_answer_not_signed_by_its_robot_is_refused() {
        let key = SiteKey::new(KEY).unwrap();
        let answer = Answer {
            request: "r1".into(),
            order: Order::Start,
            accepted: false,
            reason: Some("too hot".into()),
            error: Some(ErrorCode::Refused),
            refusals: vec![Refusal::TooHot {
                celsius: 31.5,
                max: 30.0,
                virtual_thermometer: false,
            }],
        };
        let signed = answer.sign("kitchen", &key);
        assert_eq!(signed.open("kitchen", &key), Ok(answer.clone()));
        // Another robot's, or altered, or signed with another key: refused.
        assert_eq!(signed.open("hall", &key), Err(Rejected::BadSignature));
        let mut altered = signed.clone();
        altered.answer = altered.answer.replace("false", "true");
        assert_eq!(altered.open("kitchen", &key), Err(Rejected::BadSignature));
        let other = SiteKey::new(b"another key of at least thirty-two bytes").unwrap();
        assert_eq!(
            answer.sign("kitchen", &other).open("kitchen", &key),
            Err(Rejected::BadSignature)
        );
        let mut bare = signed;
        bare.signature = "zz".into();
        assert_eq!(bare.open("kitchen", &key), Err(Rejected::BadSignature));
    }

    #[test]
    fn short_keys_are_refused_and_remembered_ids_are_bounded() {
        assert!(SiteKey::new(b"short").is_none());
        let mut v = verifier();
        let key = SiteKey::new(KEY).unwrap();
        for i in 0..MAX_SEEN + 10 {
            let signed = command("kitchen", &format!("r{i}"), NOW).sign(&key);
            assert!(v.verify(&payload(&signed), NOW).is_ok());
        }
        assert_eq!(v.seen.len(), MAX_SEEN);
        assert_eq!(v.ids.len(), MAX_SEEN);
    }
}
