//! The time of day: what the clock sensor reports and the working window is made of (R-TimeOk,
//! R-TimeKo). One type, so the configuration, the sensors and the console read and write it by
//! the same rules: `HH:MM` or `HH:MM:SS` in, `HH:MM:SS` out.

use core::fmt;
use core::str::FromStr;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Seconds in a day.
pub const SECONDS_PER_DAY: u32 = 86_400;

/// A time of day, to the second.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct TimeOfDay(u32);

/// Text that is not `HH:MM` or `HH:MM:SS`, or seconds not within a day.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("`{0}` is not a time of day (HH:MM or HH:MM:SS)")]
pub struct BadTimeOfDay(pub String);

impl TimeOfDay {
    /// Midnight.
    pub const MIDNIGHT: TimeOfDay = TimeOfDay(0);

    /// `hours:minutes`, for constants; a time outside the day fails to compile where it is a
    /// constant and panics elsewhere, so take outside input through [`TimeOfDay::parse`].
    pub const fn hm(hours: u32, minutes: u32) -> TimeOfDay {
        assert!(hours < 24 && minutes < 60, "not a time of day");
        TimeOfDay(hours * 3600 + minutes * 60)
    }

    /// The time `seconds` after midnight; `None` from a day on.
    pub fn from_seconds(seconds: u32) -> Option<TimeOfDay> {
        (seconds < SECONDS_PER_DAY).then_some(TimeOfDay(seconds))
    }

    /// `HH:MM` or `HH:MM:SS` (one or two digits each; spaces around are ignored).
    pub fn parse(text: &str) -> Result<TimeOfDay, BadTimeOfDay> {
        let bad = || BadTimeOfDay(text.chars().take(40).collect());
        let field = |part: &str, below: u32| -> Option<u32> {
            if part.is_empty() || part.len() > 2 || !part.bytes().all(|b| b.is_ascii_digit()) {
                return None;
            }
            part.parse().ok().filter(|value| *value < below)
        };
        let mut parts = text.trim().split(':');
        let (Some(h), Some(m)) = (parts.next(), parts.next()) else {
            return Err(bad());
        };
        let s = parts.next();
        if parts.next().is_some() {
            return Err(bad());
        }
        let hours = field(h, 24).ok_or_else(bad)?;
        let minutes = field(m, 60).ok_or_else(bad)?;
        let seconds = match s {
            Some(s) => field(s, 60).ok_or_else(bad)?,
            None => 0,
        };
        Ok(TimeOfDay(hours * 3600 + minutes * 60 + seconds))
    }

    /// Seconds since midnight.
    pub fn seconds(self) -> u32 {
        self.0
    }

    /// Whether `self` is inside the window `[start, end)`; a window whose start is after its
    /// end runs across midnight (22:00–02:00).
    pub fn in_window(self, start: TimeOfDay, end: TimeOfDay) -> bool {
        if start <= end {
            start <= self && self < end
        } else {
            self >= start || self < end
        }
    }
}

impl fmt::Display for TimeOfDay {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = self.0;
        write!(f, "{:02}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
    }
}

impl FromStr for TimeOfDay {
    type Err = BadTimeOfDay;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        TimeOfDay::parse(text)
    }
}

impl Serialize for TimeOfDay {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for TimeOfDay {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let text = <std::borrow::Cow<'de, str>>::deserialize(deserializer)?;
        TimeOfDay::parse(&text).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(text: &str) -> TimeOfDay {
        TimeOfDay::parse(text).unwrap()
    }

    #[test]
    fn r_time_ok_parses_hh_mm_and_hh_mm_ss() {
        assert_eq!(t("09:00").seconds(), 9 * 3600);
        assert_eq!(t("9:05").seconds(), 9 * 3600 + 300);
        assert_eq!(t(" 23:59:59 ").seconds(), 86_399);
        assert_eq!(t("00:00"), TimeOfDay::MIDNIGHT);
        assert_eq!(TimeOfDay::hm(9, 5), t("09:05"));
        for bad in [
            "24:00",
            "12:60",
            "12:00:60",
            "12",
            "12:00:00:00",
            "ab:cd",
            "",
            "-1:00",
            "123:00",
            "12:",
            "+1:00",
            "34200",
        ] {
            assert!(TimeOfDay::parse(bad).is_err(), "{bad}");
        }
        assert!("25:00"
            .parse::<TimeOfDay>()
            .unwrap_err()
            .to_string()
            .contains("25:00"));
    }

    #[test]
    fn displays_hh_mm_ss_and_counts_seconds_since_midnight() {
        assert_eq!(t("9:1").to_string(), "09:01:00");
        assert_eq!(
            TimeOfDay::from_seconds(9 * 3600 + 61).unwrap().to_string(),
            "09:01:01"
        );
        assert_eq!(
            TimeOfDay::from_seconds(86_399).unwrap().to_string(),
            "23:59:59"
        );
        assert_eq!(TimeOfDay::from_seconds(SECONDS_PER_DAY), None);
        for seconds in (0..SECONDS_PER_DAY).step_by(997) {
            let time = TimeOfDay::from_seconds(seconds).unwrap();
            assert_eq!(t(&time.to_string()), time);
        }
    }

    #[test]
    fn r_time_ko_windows_may_cross_midnight() {
        let (nine, eleven) = (t("09:00"), t("11:00"));
        assert!(nine.in_window(nine, eleven), "the start is inside");
        assert!(!eleven.in_window(nine, eleven), "the end is not");
        assert!(!t("08:59:59").in_window(nine, eleven));
        let (ten_pm, two_am) = (t("22:00"), t("02:00"));
        assert!(t("23:00").in_window(ten_pm, two_am));
        assert!(t("01:00").in_window(ten_pm, two_am));
        assert!(TimeOfDay::MIDNIGHT.in_window(ten_pm, two_am));
        assert!(!t("02:00").in_window(ten_pm, two_am));
        assert!(!t("12:00").in_window(ten_pm, two_am));
        assert!(!t("12:00").in_window(nine, nine), "an empty window");
    }

    #[test]
    fn serde_as_the_text() {
        let time = t("10:59:30");
        assert_eq!(serde_json::to_string(&time).unwrap(), r#""10:59:30""#);
        assert_eq!(
            serde_json::from_str::<TimeOfDay>(r#""10:59""#).unwrap(),
            t("10:59:00")
        );
        assert!(serde_json::from_str::<TimeOfDay>(r#""25:00""#).is_err());
        assert!(serde_json::from_str::<TimeOfDay>("39570").is_err());
    }
}
