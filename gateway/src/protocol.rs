//! The virtual robot's TCP protocol: its messages and its framing.
//!
//! Both ends use this module: the virtual room decodes [`Command`]s and encodes [`Event`]s, the
//! gateway's robot link does the opposite. Every frame is one JSON object between `;`
//! characters; writers send `;` JSON `;` newline, readers split on `;`, trim each piece and skip
//! empty ones, exactly as the original environment does.
//!
//! [`JsonFrames`] is a [`tokio_util::codec`] codec. A frame that does not parse is not a stream
//! error (that would end the connection): it comes out as an `Err(FrameError)` item, so the
//! caller can log it and keep reading.

use bytes::{Buf, BufMut, BytesMut};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::marker::PhantomData;
use tokio_util::codec::{Decoder, Encoder};

/// The byte that opens and closes every frame.
pub(crate) const DELIMITER: u8 = b';';

/// Default longest frame a reader accepts: commands and events are well under 200 bytes, so this
/// only bounds what a broken or hostile peer can make us buffer.
pub(crate) const DEFAULT_MAX_FRAME_LEN: usize = 64 * 1024;

/// How much of a bad frame goes into its error, so a huge frame cannot flood the log.
const EXCERPT_LEN: usize = 120;

/// A command from a client to the robot.
///
/// Durations are in milliseconds. A negative move duration means "until something is hit".
/// Reading is lenient where the original is: a duration may be any JSON number (rounded to whole
/// milliseconds) and `alarm` ignores its `arg`. A missing or non-numeric duration is refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(
    tag = "type",
    content = "arg",
    rename_all = "camelCase",
    try_from = "RawCommand"
)]
pub enum Command {
    /// Move forward for the given time.
    MoveForward(i64),
    /// Move backward for the given time.
    MoveBackward(i64),
    /// Rotate 90° left, taking the given time.
    TurnLeft(i64),
    /// Rotate 90° right, taking the given time.
    TurnRight(i64),
    /// Stop the current move now.
    Alarm,
}

/// A command as it arrives, before its argument is checked.
#[derive(Deserialize)]
struct RawCommand {
    #[serde(rename = "type")]
    kind: String,
    #[serde(default)]
    arg: serde_json::Value,
}

impl TryFrom<RawCommand> for Command {
    type Error = String;

    fn try_from(raw: RawCommand) -> Result<Self, Self::Error> {
        let millis = || match &raw.arg {
            serde_json::Value::Number(n) => n
                .as_i64()
                .or_else(|| n.as_f64().map(|f| f.round() as i64))
                .ok_or_else(|| format!("`{}` has an unusable duration {n}", raw.kind)),
            other => Err(format!(
                "`{}` needs a duration in milliseconds as arg, not {other}",
                raw.kind
            )),
        };
        Ok(match raw.kind.as_str() {
            "moveForward" => Command::MoveForward(millis()?),
            "moveBackward" => Command::MoveBackward(millis()?),
            "turnLeft" => Command::TurnLeft(millis()?),
            "turnRight" => Command::TurnRight(millis()?),
            "alarm" => Command::Alarm,
            other => return Err(format!("unknown command type `{other}`")),
        })
    }
}

/// An event from the robot's room to every client.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "type", content = "arg")]
pub enum Event {
    /// The room is up; sent to each client when it connects.
    #[serde(rename = "webpage-ready")]
    WebpageReady(Ready),
    /// A sonar sees the robot.
    #[serde(rename = "sonar-activated")]
    SonarActivated(SonarReport),
    /// A move of the robot was blocked.
    #[serde(rename = "collision")]
    Collision(CollisionReport),
}

impl Event {
    /// The `webpage-ready` event.
    pub fn ready() -> Self {
        Event::WebpageReady(Ready {})
    }

    /// A `collision` with the named object.
    pub(crate) fn collision(object_name: impl Into<String>) -> Self {
        Event::Collision(CollisionReport {
            object_name: object_name.into(),
        })
    }
}

/// The empty argument of `webpage-ready`; a braced struct so it is written as `{}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Ready {}

/// The argument of `sonar-activated`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct SonarReport {
    /// The sonar's configured name.
    pub sonar_name: String,
    /// Signed distance in whole floor units, sonar minus robot along `axis`.
    pub distance: i64,
    /// The axis the distance is measured along.
    pub axis: Axis,
}

/// The argument of `collision`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct CollisionReport {
    /// The obstacle's name, or [`FLOOR_BORDER`] for the room's edge.
    pub object_name: String,
}

/// The name a collision with the room's edge carries.
pub const FLOOR_BORDER: &str = "floor-border";

/// A floor axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    /// Left to right.
    X,
    /// Top to bottom.
    Y,
}

/// A frame that was read but could not be used. The stream goes on after it.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// The piece between two `;` is not a message of the expected kind: bad JSON, an unknown
    /// `type`, or an argument of the wrong type.
    #[error("invalid frame {excerpt:?}: {source}")]
    Invalid {
        /// The start of the frame.
        excerpt: String,
        /// Why it did not parse.
        source: serde_json::Error,
    },
    /// A frame grew past the maximum length; everything up to the next `;` was discarded.
    #[error("frame longer than {max} bytes discarded ({discarded} bytes)")]
    TooLong {
        /// The codec's maximum frame length.
        max: usize,
        /// How many bytes were thrown away.
        discarded: usize,
    },
    /// The peer closed the connection in the middle of a frame.
    #[error("connection closed inside a frame ({len} bytes unterminated)")]
    Truncated {
        /// How many bytes were left without a closing `;`.
        len: usize,
    },
}

/// A `;`-delimited JSON codec that decodes `D` and encodes anything serializable.
///
/// Memory is bounded: the read buffer holds at most `max_frame_len` bytes of an unfinished frame
/// (plus one read). Past that the codec discards input up to the next `;` and reports
/// [`FrameError::TooLong`] once, rather than disconnecting, so a peer that recovers is served.
pub struct JsonFrames<D> {
    max_frame_len: usize,
    /// Bytes of the current frame already dropped because it was too long.
    discarding: Option<usize>,
    /// How far the buffer was already searched for a `;`, so a slow frame is scanned once.
    scanned: usize,
    _decodes: PhantomData<fn() -> D>,
}

impl<D> JsonFrames<D> {
    /// A codec with [`DEFAULT_MAX_FRAME_LEN`].
    pub fn new() -> Self {
        Self::with_max_frame_len(DEFAULT_MAX_FRAME_LEN)
    }

    /// A codec that accepts frames up to `max_frame_len` bytes.
    pub(crate) fn with_max_frame_len(max_frame_len: usize) -> Self {
        JsonFrames {
            max_frame_len,
            discarding: None,
            scanned: 0,
            _decodes: PhantomData,
        }
    }
}

impl<D> Default for JsonFrames<D> {
    fn default() -> Self {
        Self::new()
    }
}

impl<D> fmt::Debug for JsonFrames<D> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("JsonFrames")
            .field("max_frame_len", &self.max_frame_len)
            .field("discarding", &self.discarding)
            .finish()
    }
}

impl<D: DeserializeOwned> Decoder for JsonFrames<D> {
    type Item = Result<D, FrameError>;
    type Error = std::io::Error;

    fn decode(&mut self, buf: &mut BytesMut) -> Result<Option<Self::Item>, Self::Error> {
        loop {
            let Some(offset) = buf[self.scanned..].iter().position(|&b| b == DELIMITER) else {
                if let Some(discarded) = self.discarding.as_mut() {
                    *discarded += buf.len();
                    buf.clear();
                    self.scanned = 0;
                } else if buf.len() > self.max_frame_len {
                    self.discarding = Some(buf.len());
                    buf.clear();
                    self.scanned = 0;
                } else {
                    self.scanned = buf.len();
                }
                return Ok(None);
            };
            let end = self.scanned + offset;
            self.scanned = 0;
            if let Some(discarded) = self.discarding.take() {
                buf.advance(end + 1);
                return Ok(Some(Err(FrameError::TooLong {
                    max: self.max_frame_len,
                    discarded: discarded + end,
                })));
            }
            if end > self.max_frame_len {
                buf.advance(end + 1);
                return Ok(Some(Err(FrameError::TooLong {
                    max: self.max_frame_len,
                    discarded: end,
                })));
            }
            let piece = buf.split_to(end + 1);
            let text = piece[..end].trim_ascii();
            if text.is_empty() {
                continue;
            }
            return Ok(Some(serde_json::from_slice(text).map_err(|source| {
                FrameError::Invalid {
                    excerpt: excerpt(text),
                    source,
                }
            })));
        }
    }

    fn decode_eof(&mut self, buf: &mut BytesMut) -> Result<Option<Self::Item>, Self::Error> {
        if let Some(item) = self.decode(buf)? {
            return Ok(Some(item));
        }
        let leftover = buf.trim_ascii().len() + self.discarding.take().unwrap_or(0);
        buf.clear();
        self.scanned = 0;
        if leftover == 0 {
            Ok(None)
        } else {
            Ok(Some(Err(FrameError::Truncated { len: leftover })))
        }
    }
}

impl<D, E: Serialize> Encoder<E> for JsonFrames<D> {
    type Error = std::io::Error;

    fn encode(&mut self, message: E, buf: &mut BytesMut) -> Result<(), Self::Error> {
        let json = serde_json::to_vec(&message)?;
        buf.reserve(json.len() + 3);
        buf.put_u8(DELIMITER);
        buf.put_slice(&json);
        buf.put_u8(DELIMITER);
        buf.put_u8(b'\n');
        Ok(())
    }
}

/// The start of a frame, lossily decoded, for error messages.
fn excerpt(text: &[u8]) -> String {
    let cut = &text[..text.len().min(EXCERPT_LEN)];
    let mut excerpt = String::from_utf8_lossy(cut).into_owned();
    if text.len() > EXCERPT_LEN {
        excerpt.push('…');
    }
    excerpt
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode_all(
        codec: &mut JsonFrames<Command>,
        buf: &mut BytesMut,
    ) -> Vec<Result<Command, String>> {
        let mut out = Vec::new();
        while let Some(item) = codec.decode(buf).unwrap() {
            out.push(item.map_err(|e| e.to_string()));
        }
        out
    }

    fn encode(event: Event) -> String {
        let mut buf = BytesMut::new();
        JsonFrames::<Command>::new()
            .encode(event, &mut buf)
            .unwrap();
        String::from_utf8(buf.to_vec()).unwrap()
    }

    #[test]
    fn events_are_written_byte_exact() {
        assert_eq!(
            encode(Event::ready()),
            ";{\"type\":\"webpage-ready\",\"arg\":{}};\n"
        );
        assert_eq!(
            encode(Event::collision(FLOOR_BORDER)),
            ";{\"type\":\"collision\",\"arg\":{\"objectName\":\"floor-border\"}};\n"
        );
        assert_eq!(
            encode(Event::SonarActivated(SonarReport {
                sonar_name: "sonar1".into(),
                distance: -4,
                axis: Axis::Y,
            })),
            ";{\"type\":\"sonar-activated\",\"arg\":{\"sonarName\":\"sonar1\",\"distance\":-4,\"axis\":\"y\"}};\n"
        );
    }

    #[test]
    fn commands_are_written_as_the_original_expects() {
        let mut buf = BytesMut::new();
        let mut codec = JsonFrames::<Event>::new();
        codec.encode(Command::MoveForward(300), &mut buf).unwrap();
        codec.encode(Command::Alarm, &mut buf).unwrap();
        assert_eq!(
            &buf[..],
            b";{\"type\":\"moveForward\",\"arg\":300};\n;{\"type\":\"alarm\"};\n"
        );
    }

    #[test]
    fn every_command_decodes() {
        let mut codec = JsonFrames::<Command>::new();
        let mut buf = BytesMut::from(
            &br#";{"type":"moveForward","arg":300};;{"type":"moveBackward","arg":-1};
            ;{"type":"turnLeft","arg":300};;{"type":"turnRight","arg":40};;{"type":"alarm"};"#[..],
        );
        assert_eq!(
            decode_all(&mut codec, &mut buf),
            vec![
                Ok(Command::MoveForward(300)),
                Ok(Command::MoveBackward(-1)),
                Ok(Command::TurnLeft(300)),
                Ok(Command::TurnRight(40)),
                Ok(Command::Alarm),
            ]
        );
        assert!(buf.is_empty());
    }

    #[test]
    fn commands_are_read_as_leniently_as_the_original() {
        let parse = |text: &str| serde_json::from_str::<Command>(text).map_err(|e| e.to_string());
        assert_eq!(parse(r#"{"type":"alarm","arg":{}}"#), Ok(Command::Alarm));
        assert_eq!(parse(r#"{"arg":0,"type":"alarm"}"#), Ok(Command::Alarm));
        assert_eq!(
            parse(r#"{"type":"moveForward","arg":299.6}"#),
            Ok(Command::MoveForward(300))
        );
        assert_eq!(
            parse(r#"{"type":"turnRight","arg":-5,"extra":1}"#),
            Ok(Command::TurnRight(-5))
        );
        assert!(parse(r#"{"type":"moveBackward","arg":null}"#).is_err());
        assert!(parse(r#"{"arg":300}"#).is_err());
        assert!(parse(r#"[1,2]"#).is_err());
    }

    #[test]
    fn events_round_trip() {
        let events = [
            Event::ready(),
            Event::collision("wall-1"),
            Event::SonarActivated(SonarReport {
                sonar_name: "sonar-2".into(),
                distance: 7,
                axis: Axis::X,
            }),
        ];
        let mut buf = BytesMut::new();
        let mut codec = JsonFrames::<Event>::new();
        for event in events.clone() {
            codec.encode(event, &mut buf).unwrap();
        }
        let mut decoded = Vec::new();
        while let Some(item) = codec.decode(&mut buf).unwrap() {
            decoded.push(item.unwrap());
        }
        assert_eq!(decoded, events);
    }

    #[test]
    fn a_frame_split_across_reads_waits_for_its_end() {
        let mut codec = JsonFrames::<Command>::new();
        let mut buf = BytesMut::new();
        let whole = br#";{"type":"moveForward","arg":250};"#;
        let mut out = Vec::new();
        for &byte in whole.iter() {
            buf.put_u8(byte);
            out.extend(decode_all(&mut codec, &mut buf));
        }
        assert_eq!(out, vec![Ok(Command::MoveForward(250))]);
    }

    #[test]
    fn bad_frames_are_reported_and_the_stream_goes_on() {
        let mut codec = JsonFrames::<Command>::new();
        let mut buf = BytesMut::from(
            &br#";{not json};{"type":"jump","arg":1};{"type":"turnLeft","arg":"soon"};{"type":"turnLeft"};{"type":"alarm"};"#[..],
        );
        let out = decode_all(&mut codec, &mut buf);
        assert_eq!(out.len(), 5);
        assert!(out[0].as_ref().is_err_and(|e| e.contains("{not json}")));
        assert!(out[1]
            .as_ref()
            .is_err_and(|e| e.contains("unknown command type `jump`")));
        assert!(out[2]
            .as_ref()
            .is_err_and(|e| e.contains("needs a duration")));
        assert!(out[3]
            .as_ref()
            .is_err_and(|e| e.contains("needs a duration")));
        assert_eq!(out[4], Ok(Command::Alarm));
    }

    #[test]
    fn a_too_long_frame_is_discarded_up_to_the_next_delimiter() {
        let mut codec = JsonFrames::<Command>::with_max_frame_len(64);
        let mut buf = BytesMut::new();
        let mut out = Vec::new();
        buf.put_u8(b';');
        for _ in 0..100 {
            buf.put_slice(&[b'x'; 50]);
            out.extend(decode_all(&mut codec, &mut buf));
            assert!(buf.len() <= 64 + 50, "buffer grew to {}", buf.len());
        }
        buf.put_slice(br#"xx;{"type":"alarm"};"#);
        out.extend(decode_all(&mut codec, &mut buf));
        assert_eq!(out.len(), 2, "{out:?}");
        assert!(out[0].as_ref().is_err_and(|e| e.contains("5002 bytes")));
        assert_eq!(out[1], Ok(Command::Alarm));
    }

    #[test]
    fn a_too_long_frame_in_one_read_is_discarded() {
        let mut codec = JsonFrames::<Command>::with_max_frame_len(16);
        let mut buf =
            BytesMut::from(&br#";{"type":"moveForward","arg":300};{"type":"alarm"};"#[..]);
        let out = decode_all(&mut codec, &mut buf);
        assert_eq!(out.len(), 2, "{out:?}");
        assert!(out[0].is_err());
        assert_eq!(out[1], Ok(Command::Alarm));
    }

    #[test]
    fn a_frame_cut_by_the_end_of_the_stream_is_reported() {
        let mut codec = JsonFrames::<Command>::new();
        let mut buf = BytesMut::from(&br#";{"type":"alarm"};{"type":"move"#[..]);
        assert_eq!(
            codec.decode_eof(&mut buf).unwrap().unwrap().unwrap(),
            Command::Alarm
        );
        let cut = codec.decode_eof(&mut buf).unwrap().unwrap();
        assert!(
            matches!(cut, Err(FrameError::Truncated { len: 13 })),
            "{cut:?}"
        );
        assert!(codec.decode_eof(&mut buf).unwrap().is_none());
    }

    #[test]
    fn trailing_whitespace_at_the_end_of_the_stream_is_not_a_frame() {
        let mut codec = JsonFrames::<Event>::new();
        let mut buf = BytesMut::from(&b";{\"type\":\"webpage-ready\",\"arg\":{}};\n"[..]);
        assert_eq!(
            codec.decode_eof(&mut buf).unwrap().unwrap().unwrap(),
            Event::ready()
        );
        assert!(codec.decode_eof(&mut buf).unwrap().is_none());
    }
}
