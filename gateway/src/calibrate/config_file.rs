//! The `[robot]` table of the configuration file: read as `ddr serve` would, and written
//! back with the measured keys, comments and everything else kept.

use super::CalibrateError;
use crate::config::{Config, Overrides, DEFAULT_FILE};
use crate::files::{write_atomic, Access};
use crate::robot::RobotConfig;
use std::path::Path;

/// The robot's configuration, loaded as `ddr serve` loads it (the file at `path` if it exists,
/// the `DDR_` environment, then `overrides`); defaults where nothing says otherwise.
pub fn read_robot_config(
    path: Option<&Path>,
    overrides: &Overrides,
) -> Result<RobotConfig, CalibrateError> {
    let loaded = match path {
        Some(path) => Config::load_if_there(path, overrides),
        None => Config::load(None, overrides),
    };
    loaded
        .map(|config| config.robot)
        .map_err(|error| CalibrateError::ConfigFile {
            path: path.unwrap_or(Path::new(DEFAULT_FILE)).into(),
            problem: error.to_string(),
        })
}

/// Sets every `(key, value)` in the `[robot]` table of the TOML file at `path`, in one write,
/// keeping everything else as it was, comments included. A missing file is created.
///
/// Written atomically: a temporary file in the same folder, synced, then renamed over the old
/// one, so a crash leaves the old file or the new one, never half of one.
pub(crate) fn write_robot_keys(
    path: &Path,
    keys: &[(&str, toml_edit::Value)],
) -> Result<(), CalibrateError> {
    let io = |source| CalibrateError::Io {
        path: path.into(),
        source,
    };
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(error) => return Err(io(error)),
    };
    let mut document: toml_edit::DocumentMut =
        text.parse()
            .map_err(|error: toml_edit::TomlError| CalibrateError::ConfigFile {
                path: path.into(),
                problem: error.to_string(),
            })?;
    let robot = document
        .entry("robot")
        .or_insert_with(toml_edit::table)
        .as_table_like_mut()
        .ok_or_else(|| CalibrateError::ConfigFile {
            path: path.into(),
            problem: "`robot` must be a table".into(),
        })?;
    for (key, value) in keys {
        match robot.get_mut(key).and_then(|item| item.as_value_mut()) {
            // Replace only the value, so a comment after it on its line stays.
            Some(old) => {
                let decor = old.decor().clone();
                *old = value.clone();
                *old.decor_mut() = decor;
            }
            None => {
                robot.insert(key, toml_edit::Item::Value(value.clone()));
            }
        }
    }
    write_atomic(path, document.to_string().as_bytes(), Access::AsBefore).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::RobotOverride;

    /// Sets `tile_ms` alone.
    fn write_tile_ms(path: &Path, tile_ms: u64) -> Result<(), CalibrateError> {
        let value = i64::try_from(tile_ms).unwrap_or(i64::MAX);
        write_robot_keys(path, &[("tile_ms", toml_edit::Value::from(value))])
    }

    #[test]
    fn writing_keeps_comments_and_other_keys() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ddr.toml");
        let original = "# My gateway.\n[robot]\n# measured on the lab PC\ntile_ms = 400 # old\nturn_ms = 300\n\n[mqtt]\nbroker = \"mqtt://localhost\"\n";
        std::fs::write(&path, original).unwrap();
        write_tile_ms(&path, 251).unwrap();
        let written = std::fs::read_to_string(&path).unwrap();
        assert_eq!(written, original.replace("tile_ms = 400", "tile_ms = 251"));
        assert_eq!(
            read_robot_config(Some(&path), &Overrides::default())
                .unwrap()
                .tile_ms,
            251
        );
    }

    #[test]
    fn writing_creates_a_missing_file_and_a_missing_table() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("new.toml");
        write_tile_ms(&path, 260).unwrap();
        assert_eq!(
            read_robot_config(Some(&path), &Overrides::default())
                .unwrap()
                .tile_ms,
            260
        );
        let other = dir.path().join("other.toml");
        std::fs::write(&other, "[lamp]\nperiod_ms = 1000\n").unwrap();
        write_tile_ms(&other, 270).unwrap();
        let text = std::fs::read_to_string(&other).unwrap();
        assert!(text.starts_with("[lamp]\nperiod_ms = 1000\n"), "{text}");
        assert_eq!(
            read_robot_config(Some(&other), &Overrides::default())
                .unwrap()
                .tile_ms,
            270
        );
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            2,
            "no temporary file left behind"
        );
    }

    #[test]
    fn a_robot_key_that_is_not_a_table_is_refused_and_the_file_kept() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.toml");
        std::fs::write(&path, "robot = 3\n").unwrap();
        let error = write_tile_ms(&path, 250).unwrap_err().to_string();
        assert!(error.contains("`robot` must be a table"), "{error}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "robot = 3\n");
        std::fs::write(&path, "robot = { tile_ms = 300 }\n").unwrap();
        write_tile_ms(&path, 250).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "robot = { tile_ms = 250 }\n"
        );
    }

    #[test]
    #[allow(clippy::result_large_err)] // figment's Jail decides the closure's error type
    fn the_robot_configuration_takes_the_environment_and_the_robot_flag() {
        figment::Jail::expect_with(|jail| {
            jail.create_file("mine.toml", "[robot]\ntile_ms = 251\n")?;
            jail.set_env("DDR_ROBOT__TURN_MS", "333");
            let path = Path::new("mine.toml");
            let robot =
                read_robot_config(Some(path), &Overrides::default()).map_err(|e| e.to_string())?;
            assert_eq!((robot.tile_ms, robot.turn_ms), (251, 333));
            let flag = Overrides {
                robot: Some(RobotOverride {
                    address: "10.0.0.5:8999".into(),
                }),
                ..Overrides::default()
            };
            let robot = read_robot_config(Some(Path::new("not-yet.toml")), &flag)
                .map_err(|e| e.to_string())?;
            assert_eq!(robot.address.as_deref(), Some("10.0.0.5:8999"));
            assert_eq!(robot.turn_ms, 333);
            Ok(())
        });
    }
}
