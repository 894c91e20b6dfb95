//! The `[history]` settings: on or off, where the file is, how long runs are kept.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The `[history]` table of the configuration.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct HistoryConfig {
    /// Keep the history at all; off, the event log lives in memory only.
    pub enabled: bool,
    /// The database file; unset: `history.sqlite3` in `maps_dir`.
    pub(crate) file: Option<PathBuf>,
    /// Runs and events older than this many days are deleted, at start and daily.
    pub(crate) keep_days: u32,
    /// Records that may wait for the database; past it they are dropped (and said so once).
    pub(crate) queue: usize,
}

impl Default for HistoryConfig {
    fn default() -> Self {
        HistoryConfig {
            enabled: true,
            file: None,
            keep_days: 365,
            queue: 4096,
        }
    }
}

impl HistoryConfig {
    /// The database file, given the folder the maps are saved in.
    pub(crate) fn path(&self, maps_dir: &Path) -> PathBuf {
        self.file
            .clone()
            .unwrap_or_else(|| maps_dir.join(FILE_NAME))
    }

    pub(crate) fn validate(&self) -> Result<(), String> {
        if self.keep_days == 0 {
            return Err("keep_days: zero would delete every run as it is written".into());
        }
        if self.queue == 0 {
            return Err("queue: zero".into());
        }
        Ok(())
    }
}

/// The default file name, in `maps_dir`.
pub const FILE_NAME: &str = "history.sqlite3";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_file_defaults_to_the_maps_folder_and_nonsense_is_refused() {
        let config = HistoryConfig::default();
        assert_eq!(
            config.path(Path::new("data")),
            Path::new("data").join(FILE_NAME)
        );
        let mine = HistoryConfig {
            file: Some("/srv/ddr/runs.sqlite3".into()),
            ..HistoryConfig::default()
        };
        assert_eq!(
            mine.path(Path::new("data")),
            Path::new("/srv/ddr/runs.sqlite3")
        );
        assert!(config.validate().is_ok());
        for bad in [
            HistoryConfig {
                keep_days: 0,
                ..HistoryConfig::default()
            },
            HistoryConfig {
                queue: 0,
                ..HistoryConfig::default()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }
}
