//! Users: a TOML file of names, roles and argon2id password hashes.
//!
//! Only hashes are stored. Verifying an unknown user runs the same hash against a dummy, so
//! the answer and its timing say nothing about which names exist.
//!
//! The running gateway holds the file as [`LiveUsers`]: reread when it changes (or on SIGHUP),
//! so removing a user, or changing a password or a role, takes effect at once. Every token
//! carries its user's [`User::stamp`], which any such change alters. `ddr user` edits the file
//! under a lock ([`EditLock`]), so two runs at once cannot lose each other's change.
//!
//! # Layout
//! - this file: the store (the file, its users, their hashes) and the edit lock.
//! - [`checkers`]: password checks on threads of their own.
//! - [`live`]: the users the running gateway holds, reread when the file changes.

pub(crate) mod checkers;
pub(crate) mod live;

pub(crate) use checkers::Checkers;
pub(crate) use live::LiveUsers;

use crate::files::{write_atomic, Access};
use argon2::password_hash::rand_core::OsRng;
use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use argon2::Argon2;
use rand::distributions::{Alphanumeric, DistString};
use serde::{Deserialize, Serialize};
pub use shared::api::Role;
use std::path::{Path, PathBuf};

/// One user as stored.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct User {
    pub(crate) name: String,
    pub(crate) role: Role,
    /// The argon2id PHC string; never the password.
    pub(crate) hash: String,
    /// On a fleet: the robots an operator may START and STOP; unset, every robot. They view
    /// the rest. A gateway serving its own robot ignores it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) robots: Option<Vec<String>>,
}

#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct UsersFile {
    #[serde(default, rename = "user")]
    users: Vec<User>,
}

#[derive(Debug, thiserror::Error)]
pub enum UsersError {
    #[error("cannot read the users file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the users file {path}: {source}")]
    Parse {
        path: PathBuf,
        source: toml::de::Error,
    },
    #[error("cannot write the users file {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot hash the password: {0}")]
    Hash(String),
    #[error("there is already a user named {0:?}")]
    Exists(String),
    #[error("there is no user named {0:?}")]
    Unknown(String),
    #[error("{0:?} is not a user name: use 1 to 64 letters, digits, '.', '-' or '_'")]
    BadName(String),
    #[error("the password must have at least {MIN_PASSWORD} characters")]
    ShortPassword,
    #[error("cannot lock the users file {path}: {source}")]
    Lock {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// The shortest password `ddr user add` accepts.
pub(crate) const MIN_PASSWORD: usize = 8;

/// The users, as read from their file.
#[derive(Clone, Debug)]
pub struct Users {
    path: PathBuf,
    users: Vec<User>,
    /// Verified against when the name is unknown, so both answers cost the same.
    dummy: String,
}

impl User {
    /// Whether this user may START and STOP `robot` of a fleet.
    pub(crate) fn operates(&self, robot: &str) -> bool {
        self.role == Role::Operator
            && self
                .robots
                .as_ref()
                .is_none_or(|robots| robots.iter().any(|r| r == robot))
    }

    /// A fingerprint of the user's role and password hash, put in every token issued to them:
    /// a new password (a new salt and hash) or a new role changes it, and so ends their
    /// tokens. A digest, so a token says nothing about the hash (not even its salt).
    pub fn stamp(&self) -> String {
        let mut context = ring::digest::Context::new(&ring::digest::SHA256);
        context.update(self.role.as_str().as_bytes());
        context.update(b"\0");
        context.update(self.hash.as_bytes());
        if let Some(robots) = &self.robots {
            for robot in robots {
                context.update(b"\0");
                context.update(robot.as_bytes());
            }
        }
        let digest = context.finish();
        digest.as_ref()[..12]
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }
}

/// An argon2id hash of `password` with a fresh salt, as a PHC string.
pub(crate) fn hash_password(password: &str) -> Result<String, UsersError> {
    let salt = SaltString::generate(&mut OsRng);
    Argon2::default()
        .hash_password(password.as_bytes(), &salt)
        .map(|h| h.to_string())
        .map_err(|e| UsersError::Hash(e.to_string()))
}

/// Whether `password` matches `hash`; argon2 compares the digests in constant time.
fn verify_password(password: &str, hash: &str) -> bool {
    PasswordHash::new(hash)
        .map(|parsed| {
            Argon2::default()
                .verify_password(password.as_bytes(), &parsed)
                .is_ok()
        })
        .unwrap_or(false)
}

/// A random password for the first operator.
pub fn random_password() -> String {
    Alphanumeric.sample_string(&mut OsRng, 20)
}

/// A user name as it may go into a log line: control characters and escapes shown escaped
/// (a newline cannot forge a line, an escape sequence cannot reach a terminal), at most 64
/// characters.
pub(crate) fn for_log(name: &str) -> String {
    const MAX: usize = 64;
    let mut out: String = name
        .chars()
        .take(MAX)
        .flat_map(char::escape_debug)
        .collect();
    if name.chars().nth(MAX).is_some() {
        out.push('…');
    }
    out
}

fn check_name(name: &str) -> Result<(), UsersError> {
    let ok = (1..=64).contains(&name.len())
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_'));
    if ok {
        Ok(())
    } else {
        Err(UsersError::BadName(name.to_owned()))
    }
}

/// The users in the file; a missing file is no users.
fn read_file(path: &Path) -> Result<Vec<User>, UsersError> {
    let file = match std::fs::read_to_string(path) {
        Ok(text) => toml::from_str::<UsersFile>(&text).map_err(|source| UsersError::Parse {
            path: path.to_owned(),
            source,
        })?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => UsersFile::default(),
        Err(source) => {
            return Err(UsersError::Read {
                path: path.to_owned(),
                source,
            })
        }
    };
    Ok(file.users)
}

impl Users {
    /// Reads the users file; a missing file is no users.
    pub fn load(path: &Path) -> Result<Users, UsersError> {
        Ok(Users {
            path: path.to_owned(),
            users: read_file(path)?,
            dummy: hash_password(&random_password())?,
        })
    }

    /// The file as it is now, keeping this one's dummy hash (making one costs a hash).
    pub(crate) fn reread(&self) -> Result<Users, UsersError> {
        Ok(Users {
            path: self.path.clone(),
            users: read_file(&self.path)?,
            dummy: self.dummy.clone(),
        })
    }

    pub fn find(&self, name: &str) -> Option<&User> {
        self.users.iter().find(|u| u.name == name)
    }

    /// Changes a user's role.
    pub(crate) fn set_role(&mut self, name: &str, role: Role) -> Result<(), UsersError> {
        let user = self
            .users
            .iter_mut()
            .find(|u| u.name == name)
            .ok_or_else(|| UsersError::Unknown(name.to_owned()))?;
        user.role = role;
        Ok(())
    }

    /// Changes a user's password.
    /// Limits what `name` operates on a fleet to `robots` (`None`: every robot).
    pub fn set_robots(
        &mut self,
        name: &str,
        robots: Option<Vec<String>>,
    ) -> Result<(), UsersError> {
        let user = self
            .users
            .iter_mut()
            .find(|u| u.name == name)
            .ok_or_else(|| UsersError::Unknown(name.to_owned()))?;
        user.robots = robots;
        Ok(())
    }

    pub(crate) fn set_password(&mut self, name: &str, password: &str) -> Result<(), UsersError> {
        if password.chars().count() < MIN_PASSWORD {
            return Err(UsersError::ShortPassword);
        }
        let hash = hash_password(password)?;
        let user = self
            .users
            .iter_mut()
            .find(|u| u.name == name)
            .ok_or_else(|| UsersError::Unknown(name.to_owned()))?;
        user.hash = hash;
        Ok(())
    }

    /// Reads the users file, creating it with one operator `admin` and a random password if
    /// it does not exist. Returns the password when it made one, to be shown once.
    pub(crate) fn load_or_create(path: &Path) -> Result<(Users, Option<String>), UsersError> {
        if path.exists() {
            return Ok((Users::load(path)?, None));
        }
        let mut users = Users::load(path)?;
        let password = random_password();
        users.add("admin", Role::Operator, &password)?;
        users.save()?;
        Ok((users, Some(password)))
    }

    pub fn list(&self) -> &[User] {
        &self.users
    }

    /// The user's role if the password is right. Same cost and answer for an unknown name.
    pub fn verify(&self, name: &str, password: &str) -> Option<Role> {
        self.authenticate(name, password).map(|user| user.role)
    }

    /// The user if the password is right. Same cost and answer for an unknown name.
    pub(crate) fn authenticate(&self, name: &str, password: &str) -> Option<&User> {
        match self.find(name) {
            Some(user) => verify_password(password, &user.hash).then_some(user),
            None => {
                verify_password(password, &self.dummy);
                None
            }
        }
    }

    pub fn add(&mut self, name: &str, role: Role, password: &str) -> Result<(), UsersError> {
        check_name(name)?;
        if password.chars().count() < MIN_PASSWORD {
            return Err(UsersError::ShortPassword);
        }
        if self.users.iter().any(|u| u.name == name) {
            return Err(UsersError::Exists(name.to_owned()));
        }
        self.users.push(User {
            name: name.to_owned(),
            role,
            hash: hash_password(password)?,
            robots: None,
        });
        Ok(())
    }

    pub(crate) fn remove(&mut self, name: &str) -> Result<(), UsersError> {
        let before = self.users.len();
        self.users.retain(|u| u.name != name);
        if self.users.len() == before {
            return Err(UsersError::Unknown(name.to_owned()));
        }
        Ok(())
    }

    /// Writes the file atomically, readable only by its owner.
    pub fn save(&self) -> Result<(), UsersError> {
        let err = |source| UsersError::Write {
            path: self.path.clone(),
            source,
        };
        let text = toml::to_string(&UsersFile {
            users: self.users.clone(),
        })
        .map_err(|e| err(std::io::Error::other(e)))?;
        write_atomic(&self.path, text.as_bytes(), Access::Private).map_err(err)
    }
}

/// Holds the lock on a users file while it is read, changed and written back. The lock is on
/// a file beside it, since the users file itself is replaced whole (renamed over) on save.
pub(crate) struct EditLock {
    _file: std::fs::File,
}

impl EditLock {
    /// Waits until no one else edits `path`.
    pub(crate) fn take(path: &Path) -> Result<EditLock, UsersError> {
        let mut name = path.as_os_str().to_owned();
        name.push(".lock");
        let lock_path = PathBuf::from(name);
        let err = |source| UsersError::Lock {
            path: lock_path.clone(),
            source,
        };
        let file = crate::files::open_private(&lock_path).map_err(err)?;
        file.lock().map_err(err)?;
        Ok(EditLock { _file: file })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn r_auth_users_round_trip_and_unknown_names_answer_like_wrong_passwords() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("users.toml");
        let (mut users, password) = Users::load_or_create(&path).unwrap();
        let password = password.unwrap();
        assert_eq!(users.verify("admin", &password), Some(Role::Operator));
        assert_eq!(users.verify("admin", "wrong-password"), None);
        assert_eq!(users.verify("nobody", &password), None);
        users.add("vic", Role::Viewer, "viewer-pass").unwrap();
        assert!(matches!(
            users.add("vic", Role::Viewer, "viewer-pass"),
            Err(UsersError::Exists(_))
        ));
        assert!(matches!(
            users.add("eve", Role::Viewer, "short"),
            Err(UsersError::ShortPassword)
        ));
        assert!(matches!(
            users.add("../x", Role::Viewer, "long-enough"),
            Err(UsersError::BadName(_))
        ));
        users.save().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(!text.contains(&password) && !text.contains("viewer-pass"));
        assert!(text.contains("$argon2id$"));
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&path).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600);
        }
        let mut again = Users::load(&path).unwrap();
        assert_eq!(again.verify("vic", "viewer-pass"), Some(Role::Viewer));
        again.remove("vic").unwrap();
        assert!(again.remove("vic").is_err());
        // An existing file is never replaced by a new admin.
        let (_, none) = Users::load_or_create(&path).unwrap();
        assert!(none.is_none());
    }
}
