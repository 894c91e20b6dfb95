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
pub(crate) enum Access {
    /// Only its owner (0600): secrets, password hashes, the saved map.
    Private,
    /// As the file it replaces; only its owner when there is none, since a configuration may
    /// hold passwords.
    AsBefore,
}

/// Creates `folder` and any parent missing, each readable by the gateway's user only (0700):
/// the gateway's data (history, maps, users, secrets) is nobody else's. A folder that exists
/// already is left as it is.
pub(crate) fn create_private_dir_all(folder: &Path) -> io::Result<()> {
    let mut builder = fs::DirBuilder::new();
    builder.recursive(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::DirBuilderExt;
        builder.mode(0o700);
    }
    builder.create(folder)
}

/// Makes an existing folder the owner's only (0700): the gateway's data folder.
pub(crate) fn make_private_dir(folder: &Path) -> io::Result<()> {
    match mode(0o700) {
        Some(permissions) => fs::set_permissions(folder, permissions),
        None => Ok(()),
    }
}

/// Makes an existing file readable by its owner only (0600); nothing if it does not exist.
pub(crate) fn make_private(path: &Path) -> io::Result<()> {
    match fs::metadata(path) {
        Ok(_) => match mode(0o600) {
            Some(permissions) => fs::set_permissions(path, permissions),
            None => Ok(()),
        },
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e),
    }
}

/// Opens `path` for writing, creating it readable by its owner only (0600) if need be, and
/// the folder too (0700); an existing file is made 0600. Not truncated.
pub(crate) fn open_private(path: &Path) -> io::Result<File> {
    if let Some(folder) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        create_private_dir_all(folder)?;
    }
    let mut options = fs::OpenOptions::new();
    options.create(true).truncate(false).write(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(0o600);
    }
    let file = options.open(path)?;
    make_private(path)?;
    Ok(file)
}

/// Writes `bytes` to `path` atomically, creating the folder if need be (0700).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8], access: Access) -> io::Result<()> {
    let folder = match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => parent,
        _ => Path::new("."),
    };
    create_private_dir_all(folder)?;
    let permissions = match access {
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
        write_atomic(&path, b"a long first version", Access::Private).unwrap();
        write_atomic(&path, b"short", Access::Private).unwrap();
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
        assert!(write_atomic(&path, b"new", Access::Private).is_err());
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
        let config = dir.path().join("ddr.toml");
        write_atomic(&config, b"new", Access::AsBefore).unwrap();
        assert_eq!(mode_of(&config), 0o600, "a new configuration is private");
        fs::set_permissions(&config, Permissions::from_mode(0o640)).unwrap();
        write_atomic(&config, b"edited", Access::AsBefore).unwrap();
        assert_eq!(mode_of(&config), 0o640);
    }

    #[cfg(unix)]
    #[test]
    fn created_folders_and_opened_files_are_the_owner_s_only() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let mode_of = |path: &Path| fs::metadata(path).unwrap().permissions().mode() & 0o777;
        let file = dir.path().join("data/deeper/history.db");
        open_private(&file).unwrap();
        assert_eq!(mode_of(&file), 0o600);
        assert_eq!(mode_of(file.parent().unwrap()), 0o700);
        assert_eq!(mode_of(&dir.path().join("data")), 0o700);
        let old = dir.path().join("old");
        fs::write(&old, b"x").unwrap();
        fs::set_permissions(&old, Permissions::from_mode(0o644)).unwrap();
        open_private(&old).unwrap();
        assert_eq!(mode_of(&old), 0o600);
        write_atomic(&dir.path().join("maps/m"), b"m", Access::Private).unwrap();
        assert_eq!(mode_of(&dir.path().join("maps")), 0o700);
    }
}
