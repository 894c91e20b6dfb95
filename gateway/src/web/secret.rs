//! The JWT signing secret: how strong it must be, and the private file it is kept in when the
//! configuration does not give one.

use crate::files::{write_atomic, Access};
use rand::distributions::{Alphanumeric, DistString};
use std::path::Path;

/// The shortest secret accepted, in bytes: HS256 wants at least its output size.
pub(crate) const MIN_SECRET: usize = 32;
/// The fewest different bytes a secret must have: `aaaa…` or `abab…` is long but guessable.
pub(crate) const MIN_DISTINCT: usize = 16;

/// Why a secret is refused, if it is.
pub(crate) fn secret_weakness(secret: &[u8]) -> Option<SecretError> {
    if secret.len() < MIN_SECRET {
        return Some(SecretError::TooShort);
    }
    let mut seen = [false; 256];
    for b in secret {
        seen[usize::from(*b)] = true;
    }
    if seen.iter().filter(|s| **s).count() < MIN_DISTINCT {
        return Some(SecretError::TooRegular);
    }
    None
}

#[derive(Debug, thiserror::Error)]
pub enum SecretError {
    #[error("the JWT secret must have at least {MIN_SECRET} bytes")]
    TooShort,
    #[error("the JWT secret must have at least {MIN_DISTINCT} different bytes")]
    TooRegular,
    #[error("the JWT secret file {path}: {source}")]
    File {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
}

/// The secret: the configured one, else the file's, else a new random one written to the file
/// readable only by its owner.
pub(crate) fn load_or_create_secret(
    configured: Option<&str>,
    file: &Path,
) -> Result<Vec<u8>, SecretError> {
    let err = |source| SecretError::File {
        path: file.to_owned(),
        source,
    };
    let secret = match configured {
        Some(s) => s.as_bytes().to_vec(),
        None => match std::fs::read(file) {
            Ok(bytes) => trim(bytes),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                // 64 letters and digits: about 380 bits, and text an editor shows as it is.
                let fresh = Alphanumeric.sample_string(&mut rand::rngs::OsRng, 64);
                write_atomic(file, fresh.as_bytes(), Access::Private).map_err(err)?;
                tracing::info!(file = %file.display(), "generated a new JWT secret");
                fresh.into_bytes()
            }
            Err(e) => return Err(err(e)),
        },
    };
    if let Some(weakness) = secret_weakness(&secret) {
        return Err(weakness);
    }
    if configured.is_none() {
        warn_if_shared(file);
    }
    Ok(secret)
}

/// Warns when a secret's file may be read by others than its owner.
fn warn_if_shared(file: &Path) {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        if let Ok(metadata) = std::fs::metadata(file) {
            if metadata.permissions().mode() & 0o077 != 0 {
                tracing::warn!(
                    file = %file.display(),
                    "the JWT secret file may be read by others: chmod 600 it"
                );
            }
        }
    }
}

fn trim(mut bytes: Vec<u8>) -> Vec<u8> {
    while bytes.last().is_some_and(|b| b.is_ascii_whitespace()) {
        bytes.pop();
    }
    bytes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn r_auth_the_secret_is_generated_once_and_private() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("jwt-secret");
        let first = load_or_create_secret(None, &file).unwrap();
        assert_eq!(load_or_create_secret(None, &file).unwrap(), first);
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&file).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600);
        }
        assert!(matches!(
            load_or_create_secret(Some("short"), &file),
            Err(SecretError::TooShort)
        ));
        let repeated = "a".repeat(64);
        assert!(matches!(
            load_or_create_secret(Some(&repeated), &file),
            Err(SecretError::TooRegular)
        ));
        let few = "0123456789abcde".repeat(4);
        assert!(matches!(
            load_or_create_secret(Some(&few), &file),
            Err(SecretError::TooRegular)
        ));
    }
}
