//! Sensor payloads, both ways: what a thermometer or a clock may publish, parsed and checked,
//! and what the virtual sensors and `ddr sensor` publish. Pure functions.

use shared::TimeOfDay;

/// Seconds in a day; a time of day is below this.
pub(crate) use shared::time::SECONDS_PER_DAY;

/// The coldest temperature accepted, in °C.
pub(crate) const MIN_TEMPERATURE: f64 = -50.0;

/// The hottest temperature accepted, in °C.
pub(crate) const MAX_TEMPERATURE: f64 = 100.0;

/// Payloads longer than this are refused unread: a sensor value is a few bytes.
pub(crate) const MAX_PAYLOAD_LEN: usize = 1024;

/// Why a payload is not a reading.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PayloadError {
    #[error("payload of {0} bytes is too long (at most {MAX_PAYLOAD_LEN})")]
    TooLong(usize),
    #[error("payload is not UTF-8 text")]
    NotText,
    #[error("payload is empty")]
    Empty,
    #[error("`{0}` is not a number")]
    NotANumber(String),
    #[error("{0} is not a finite number")]
    NotFinite(f64),
    #[error("{0} °C is outside {MIN_TEMPERATURE}..={MAX_TEMPERATURE} °C")]
    TemperatureOutOfRange(f64),
    #[error("`{0}` is not a time of day (HH:MM, HH:MM:SS or seconds since midnight)")]
    NotATime(String),
    #[error("the JSON object has no field `{0}`")]
    MissingField(String),
    #[error("a JSON object, but no field is configured to read it from")]
    NoFieldConfigured,
    #[error("not valid JSON: {0}")]
    BadJson(String),
}

/// A short, printable piece of a payload, for error messages and logs.
pub(crate) fn excerpt(text: &str) -> String {
    const LEN: usize = 40;
    let mut out: String = text.chars().take(LEN).collect();
    if text.chars().count() > LEN {
        out.push('…');
    }
    out.escape_debug().to_string()
}

/// The payload as trimmed text, within the size limit.
fn payload_text(payload: &[u8]) -> Result<&str, PayloadError> {
    if payload.len() > MAX_PAYLOAD_LEN {
        return Err(PayloadError::TooLong(payload.len()));
    }
    let text = std::str::from_utf8(payload)
        .map_err(|_| PayloadError::NotText)?
        .trim();
    if text.is_empty() {
        return Err(PayloadError::Empty);
    }
    Ok(text)
}

/// The value a payload carries: the configured field of a JSON object, or the payload itself.
/// A JSON string (`"10:00"`) is unquoted.
fn payload_value(text: &str, field: Option<&str>) -> Result<serde_json::Value, PayloadError> {
    if text.starts_with('{') {
        let serde_json::Value::Object(mut object) =
            serde_json::from_str(text).map_err(|err| PayloadError::BadJson(err.to_string()))?
        else {
            return Err(PayloadError::BadJson(excerpt(text)));
        };
        let field = field.ok_or(PayloadError::NoFieldConfigured)?;
        object
            .remove(field)
            .ok_or_else(|| PayloadError::MissingField(field.to_owned()))
    } else if text.starts_with('"') {
        serde_json::from_str(text).map_err(|err| PayloadError::BadJson(err.to_string()))
    } else {
        Ok(serde_json::Value::String(text.to_owned()))
    }
}

pub(crate) fn check_temperature(celsius: f64) -> Result<f64, PayloadError> {
    if !celsius.is_finite() {
        return Err(PayloadError::NotFinite(celsius));
    }
    if !(MIN_TEMPERATURE..=MAX_TEMPERATURE).contains(&celsius) {
        return Err(PayloadError::TemperatureOutOfRange(celsius));
    }
    Ok(celsius)
}

/// A decimal number as people and sensors write it. Rust's `f64` parser also takes `NaN`, `inf`
/// and `infinity`; those are not readings.
fn parse_number(text: &str) -> Result<f64, PayloadError> {
    let text = text.trim();
    let plain = !text.is_empty()
        && text
            .chars()
            .all(|c| c.is_ascii_digit() || matches!(c, '-' | '+' | '.' | 'e' | 'E'));
    if !plain {
        return Err(PayloadError::NotANumber(excerpt(text)));
    }
    text.parse::<f64>()
        .map_err(|_| PayloadError::NotANumber(excerpt(text)))
}

/// Parses a thermometer payload; `field` is the JSON field to read, if configured.
pub(crate) fn parse_temperature(payload: &[u8], field: Option<&str>) -> Result<f64, PayloadError> {
    let text = payload_text(payload)?;
    let celsius = match payload_value(text, field)? {
        serde_json::Value::Number(number) => number
            .as_f64()
            .ok_or_else(|| PayloadError::NotANumber(number.to_string()))?,
        serde_json::Value::String(text) => parse_number(&text)?,
        other => return Err(PayloadError::NotANumber(excerpt(&other.to_string()))),
    };
    check_temperature(celsius)
}

/// Parses `HH:MM`, `HH:MM:SS` (as [`TimeOfDay`] does) or whole seconds since midnight.
fn parse_time_text(text: &str) -> Result<u32, PayloadError> {
    let bad = || PayloadError::NotATime(excerpt(text));
    if !text.contains(':') {
        return seconds_of_day(parse_number(text).map_err(|_| bad())?).ok_or_else(bad);
    }
    TimeOfDay::parse(text)
        .map(TimeOfDay::seconds)
        .map_err(|_| bad())
}

/// Seconds since midnight from a number: non-negative, below a day; a fraction is dropped.
fn seconds_of_day(seconds: f64) -> Option<u32> {
    if seconds.is_finite() && (0.0..f64::from(SECONDS_PER_DAY)).contains(&seconds) {
        // In range, so the cast is exact after flooring.
        Some(seconds.floor() as u32)
    } else {
        None
    }
}

/// Parses a clock payload; `field` is the JSON field to read, if configured.
pub(crate) fn parse_time_of_day(payload: &[u8], field: Option<&str>) -> Result<u32, PayloadError> {
    let text = payload_text(payload)?;
    match payload_value(text, field)? {
        serde_json::Value::Number(number) => number
            .as_f64()
            .and_then(seconds_of_day)
            .ok_or_else(|| PayloadError::NotATime(number.to_string())),
        serde_json::Value::String(text) => parse_time_text(text.trim()),
        other => Err(PayloadError::NotATime(excerpt(&other.to_string()))),
    }
}

/// `HH:MM:SS` for a time of day in seconds since midnight (past a day, the day is dropped).
pub(crate) fn format_time_of_day(seconds: u32) -> String {
    TimeOfDay::from_seconds(seconds % SECONDS_PER_DAY)
        .unwrap_or_default()
        .to_string()
}

/// The payload a thermometer publishes: `{"<field>": 21.5}`, or a plain number with no field.
pub(crate) fn temperature_payload(celsius: f64, field: Option<&str>) -> String {
    let number = serde_json::Value::from(celsius);
    match field {
        Some(field) => serde_json::json!({ field: number }).to_string(),
        None => number.to_string(),
    }
}

/// The payload a clock publishes: `{"<field>": "09:30:00"}`, or plain `09:30:00` with no field.
pub(crate) fn time_of_day_payload(seconds: u32, field: Option<&str>) -> String {
    let text = format_time_of_day(seconds);
    match field {
        Some(field) => serde_json::json!({ field: text }).to_string(),
        None => text,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: Option<&str> = Some("temperature");
    const F: Option<&str> = Some("time");

    #[test]
    fn temperatures_parse_as_plain_numbers_or_json() {
        assert_eq!(parse_temperature(b"21.5", T), Ok(21.5));
        assert_eq!(parse_temperature(b" -3 \n", None), Ok(-3.0));
        assert_eq!(parse_temperature(b"1e1", None), Ok(10.0));
        assert_eq!(
            parse_temperature(br#"{"temperature": 22.25}"#, T),
            Ok(22.25)
        );
        assert_eq!(
            parse_temperature(br#"{"battery":90,"temperature":"23.5","humidity":40}"#, T),
            Ok(23.5)
        );
        assert_eq!(parse_temperature(br#""24""#, None), Ok(24.0));
        assert_eq!(parse_temperature(b"100", None), Ok(100.0));
        assert_eq!(parse_temperature(b"-50", None), Ok(-50.0));
    }

    #[test]
    fn bad_temperatures_are_refused() {
        assert_eq!(
            parse_temperature(br#"{"humidity": 40}"#, T),
            Err(PayloadError::MissingField("temperature".into()))
        );
        assert_eq!(
            parse_temperature(br#"{"temperature": 20}"#, None),
            Err(PayloadError::NoFieldConfigured)
        );
        assert!(matches!(
            parse_temperature(b"warm", T),
            Err(PayloadError::NotANumber(_))
        ));
        assert!(matches!(
            parse_temperature(b"NaN", T),
            Err(PayloadError::NotANumber(_))
        ));
        assert!(matches!(
            parse_temperature(b"inf", T),
            Err(PayloadError::NotANumber(_))
        ));
        assert!(matches!(
            parse_temperature(b"-infinity", T),
            Err(PayloadError::NotANumber(_))
        ));
        assert!(matches!(
            parse_temperature(b"1e400", T),
            Err(PayloadError::NotFinite(_))
        ));
        assert!(matches!(
            parse_temperature(br#"{"temperature": 1e400}"#, T),
            Err(PayloadError::BadJson(_)) | Err(PayloadError::NotFinite(_))
        ));
        assert_eq!(
            parse_temperature(b"100.5", T),
            Err(PayloadError::TemperatureOutOfRange(100.5))
        );
        assert_eq!(
            parse_temperature(b"-273", T),
            Err(PayloadError::TemperatureOutOfRange(-273.0))
        );
        assert_eq!(parse_temperature(b"", T), Err(PayloadError::Empty));
        assert_eq!(parse_temperature(b"   ", T), Err(PayloadError::Empty));
        assert_eq!(
            parse_temperature(&[0xff, 0xfe], T),
            Err(PayloadError::NotText)
        );
        assert!(matches!(
            parse_temperature(b"{not json", T),
            Err(PayloadError::BadJson(_))
        ));
        assert!(matches!(
            parse_temperature(br#"{"temperature": true}"#, T),
            Err(PayloadError::NotANumber(_))
        ));
        assert!(matches!(
            parse_temperature(b"21,5", T),
            Err(PayloadError::NotANumber(_))
        ));
        let huge = vec![b'1'; MAX_PAYLOAD_LEN + 1];
        assert_eq!(
            parse_temperature(&huge, T),
            Err(PayloadError::TooLong(MAX_PAYLOAD_LEN + 1))
        );
        let huge_json = format!(r#"{{"temperature": 20, "pad": "{}"}}"#, "x".repeat(5000));
        assert!(matches!(
            parse_temperature(huge_json.as_bytes(), T),
            Err(PayloadError::TooLong(_))
        ));
    }

    #[test]
    fn times_parse_in_every_accepted_form() {
        assert_eq!(parse_time_of_day(b"09:30", F), Ok(9 * 3600 + 30 * 60));
        assert_eq!(parse_time_of_day(b"9:05:07", F), Ok(9 * 3600 + 5 * 60 + 7));
        assert_eq!(parse_time_of_day(b"23:59:59", None), Ok(86_399));
        assert_eq!(parse_time_of_day(b"00:00", None), Ok(0));
        assert_eq!(parse_time_of_day(b"34200", F), Ok(34_200));
        assert_eq!(parse_time_of_day(b"34200.9", F), Ok(34_200));
        assert_eq!(parse_time_of_day(br#"{"time":"10:59:30"}"#, F), Ok(39_570));
        assert_eq!(parse_time_of_day(br#"{"time":36000}"#, F), Ok(36_000));
        assert_eq!(parse_time_of_day(br#""11:00""#, None), Ok(39_600));
    }

    #[test]
    fn bad_times_are_refused() {
        for bad in [
            &b"24:00"[..],
            b"12:60",
            b"12:00:60",
            b"1:2:3:4",
            b"12:",
            b":30",
            b"-1",
            b"86400",
            b"NaN",
            b"noon",
            b"12:3x",
            b"123:00",
            b"+1:00",
        ] {
            let result = parse_time_of_day(bad, F);
            assert!(
                matches!(result, Err(PayloadError::NotATime(_))),
                "{}: {result:?}",
                String::from_utf8_lossy(bad)
            );
        }
        assert_eq!(
            parse_time_of_day(br#"{"clock":"10:00"}"#, F),
            Err(PayloadError::MissingField("time".into()))
        );
        assert!(matches!(
            parse_time_of_day(br#"{"time":90000}"#, F),
            Err(PayloadError::NotATime(_))
        ));
        assert!(matches!(
            parse_time_of_day(br#"{"time":[1]}"#, F),
            Err(PayloadError::NotATime(_))
        ));
        assert_eq!(
            parse_time_of_day(&vec![b'1'; 4096], F),
            Err(PayloadError::TooLong(4096))
        );
    }

    #[test]
    fn published_payloads_parse_back() {
        for celsius in [21.0, -12.75, 99.9] {
            for field in [T, None] {
                let payload = temperature_payload(celsius, field);
                assert_eq!(parse_temperature(payload.as_bytes(), field), Ok(celsius));
            }
        }
        assert_eq!(temperature_payload(21.0, T), r#"{"temperature":21.0}"#);
        assert_eq!(time_of_day_payload(34_200, F), r#"{"time":"09:30:00"}"#);
        assert_eq!(time_of_day_payload(39_570, None), "10:59:30");
        for seconds in [0, 1, 34_200, 86_399] {
            for field in [F, None] {
                let payload = time_of_day_payload(seconds, field);
                assert_eq!(parse_time_of_day(payload.as_bytes(), field), Ok(seconds));
            }
        }
    }

    #[test]
    fn excerpts_are_short_and_printable() {
        let long = "a\n".repeat(100);
        let short = excerpt(&long);
        assert!(short.chars().count() < 100, "{short}");
        assert!(!short.contains('\n'));
    }
}
