//! Users: a TOML file of names, roles and argon2id password hashes, and `ddr user`.
//!
//! Only hashes are stored. Verifying an unknown user runs the same hash against a dummy, so
//! the answer and its timing say nothing about which names exist.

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
    pub name: String,
    pub role: Role,
    /// The argon2id PHC string; never the password.
    pub hash: String,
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
}

/// The shortest password `ddr user add` accepts.
pub const MIN_PASSWORD: usize = 8;

/// The users, as read from their file.
#[derive(Clone, Debug)]
pub struct Users {
    path: PathBuf,
    users: Vec<User>,
    /// Verified against when the name is unknown, so both answers cost the same.
    dummy: String,
}

/// An argon2id hash of `password` with a fresh salt, as a PHC string.
pub fn hash_password(password: &str) -> Result<String, UsersError> {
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

impl Users {
    /// Reads the users file; a missing file is no users.
    pub fn load(path: &Path) -> Result<Users, UsersError> {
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
        Ok(Users {
            path: path.to_owned(),
            users: file.users,
            dummy: hash_password(&random_password())?,
        })
    }

    /// Reads the users file, creating it with one operator `admin` and a random password if
    /// it does not exist. Returns the password when it made one, to be shown once.
    pub fn load_or_create(path: &Path) -> Result<(Users, Option<String>), UsersError> {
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
        match self.users.iter().find(|u| u.name == name) {
            Some(user) => verify_password(password, &user.hash).then_some(user.role),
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
        });
        Ok(())
    }

    pub fn remove(&mut self, name: &str) -> Result<(), UsersError> {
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

/// `ddr user`: manage the console's users.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The users file (default: `[web] users_file` from the configuration).
    #[arg(long, global = true)]
    pub users: Option<PathBuf>,
    /// The configuration file (default: ddr.toml in the current folder, if there is one).
    #[arg(long, env = "DDR_CONFIG", global = true)]
    pub config: Option<PathBuf>,
    #[command(subcommand)]
    pub action: Action,
}

#[derive(clap::Subcommand, Debug)]
pub enum Action {
    /// Add a user; asks for the password twice, or reads one line from stdin.
    Add {
        name: String,
        #[arg(long, value_enum)]
        role: RoleArg,
        /// Read the password from the first line of standard input.
        #[arg(long)]
        password_stdin: bool,
    },
    /// List the users and their roles.
    List,
    /// Remove a user.
    Remove { name: String },
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum RoleArg {
    Operator,
    Viewer,
}

impl From<RoleArg> for Role {
    fn from(r: RoleArg) -> Role {
        match r {
            RoleArg::Operator => Role::Operator,
            RoleArg::Viewer => Role::Viewer,
        }
    }
}

/// Runs `ddr user`.
pub fn run(args: Args) -> anyhow::Result<std::process::ExitCode> {
    use anyhow::Context;
    let path = match args.users {
        Some(path) => path,
        None => {
            crate::config::Config::load(args.config.as_deref(), &Default::default())?
                .web
                .users_file
        }
    };
    let mut users = Users::load(&path)?;
    match args.action {
        Action::List => {
            for user in users.list() {
                println!("{}\t{}", user.name, user.role.as_str());
            }
        }
        Action::Remove { name } => {
            users.remove(&name)?;
            users.save()?;
            eprintln!("removed {name}");
        }
        Action::Add {
            name,
            role,
            password_stdin,
        } => {
            let password = if password_stdin || !std::io::IsTerminal::is_terminal(&std::io::stdin())
            {
                let mut line = String::new();
                std::io::stdin()
                    .read_line(&mut line)
                    .context("cannot read the password")?;
                line.trim_end_matches(['\r', '\n']).to_owned()
            } else {
                let first = rpassword::prompt_password(format!("password for {name}: "))
                    .context("cannot read the password")?;
                let again =
                    rpassword::prompt_password("again: ").context("cannot read the password")?;
                anyhow::ensure!(first == again, "the passwords differ");
                first
            };
            users.add(&name, role.into(), &password)?;
            users.save()?;
            eprintln!("added {name} ({})", Role::from(role).as_str());
        }
    }
    Ok(std::process::ExitCode::SUCCESS)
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
