//! Files replaced whole: the saved map, the users file, the JWT secret, the configuration
//! `ddr calibrate --write` edits. A crash leaves the old file or the new one, never half of one.
//!
//! The bytes go to a temporary file in the same folder (a rename is atomic only within one
//! file system), which is synced, renamed over the target, and then the folder is synced so the
//! rename itself survives a power cut.

use std::fs::{self, File, Permissions};
use std::io::{self, Write};
use std::path::Path;

/// Who may read the file written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Access {
    /// Everyone (0644): the saved map.
    Shared,
    /// Only its owner (0600): secrets and password hashes.
    Private,
    /// As the file it replaces; only its owner when there is none, since a configuration may
    /// hold passwords.
    AsBefore,
}

/// Writes `bytes` to `path` atomically, creating the folder if need be.
pub fn write_atomic(path: &Path, bytes: &[u8], access: Access) -> io::Result<()> {
    let folder = match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => parent,
        _ => Path::new("."),
    };
    fs::create_dir_all(folder)?;
    let permissions = match access {
        Access::Shared => mode(0o644),
        Access::Private => mode(0o600),
        Access::AsBefore => match fs::metadata(path) {
            Ok(metadata) => Some(metadata.permissions()),
            Err(_) => mode(0o600),
        },
    };
    // Removed again if anything below fails.
    let mut temporary = tempfile::NamedTempFile::new_in(folder)?;
    if let Some(permissions) = permissions {
        temporary.as_file().set_permissions(permissions)?;
    }
    temporary.write_all(bytes)?;
    temporary.as_file().sync_all()?;
    temporary.persist(path).map_err(|error| error.error)?;
    // Not every platform can open a folder to sync it; the rename has happened either way.
    if let Ok(folder) = File::open(folder) {
        folder.sync_all().ok();
    }
    Ok(())
}

#[cfg(unix)]
fn mode(mode: u32) -> Option<Permissions> {
    use std::os::unix::fs::PermissionsExt;
    Some(Permissions::from_mode(mode))
}

#[cfg(not(unix))]
fn mode(_mode: u32) -> Option<Permissions> {
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn leftovers(folder: &Path) -> Vec<String> {
        fs::read_dir(folder)
            .unwrap()
            .map(|entry| entry.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|name| name.starts_with(".tmp"))
            .collect()
    }

    #[test]
    fn writes_replace_the_whole_file_and_create_the_folder() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("deep/er/file.txt");
        write_atomic(&path, b"a long first version", Access::Shared).unwrap();
        write_atomic(&path, b"short", Access::Shared).unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"short");
        assert!(leftovers(path.parent().unwrap()).is_empty());
    }

    #[test]
    fn a_failed_write_leaves_what_was_there_and_no_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        // A folder with something in it cannot be renamed over.
        let path = dir.path().join("taken");
        fs::create_dir(&path).unwrap();
        fs::write(path.join("inside"), b"kept").unwrap();
        assert!(write_atomic(&path, b"new", Access::Shared).is_err());
        assert_eq!(fs::read(path.join("inside")).unwrap(), b"kept");
        assert!(leftovers(dir.path()).is_empty());
    }

    #[cfg(unix)]
    #[test]
    fn secrets_are_private_and_a_replaced_file_keeps_its_permissions() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let mode_of = |path: &Path| fs::metadata(path).unwrap().permissions().mode() & 0o777;
        let secret = dir.path().join("secret");
        write_atomic(&secret, b"s", Access::Private).unwrap();
        assert_eq!(mode_of(&secret), 0o600);
        let map = dir.path().join("map");
        write_atomic(&map, b"m", Access::Shared).unwrap();
        assert_eq!(mode_of(&map), 0o644);
        let config = dir.path().join("ddr.toml");
        write_atomic(&config, b"new", Access::AsBefore).unwrap();
        assert_eq!(mode_of(&config), 0o600, "a new configuration is private");
        fs::set_permissions(&config, Permissions::from_mode(0o640)).unwrap();
        write_atomic(&config, b"edited", Access::AsBefore).unwrap();
        assert_eq!(mode_of(&config), 0o640);
    }
}
