//! Users: a TOML file of names, roles and argon2id password hashes, and `ddr user`.
//!
//! Only hashes are stored. Verifying an unknown user runs the same hash against a dummy, so
//! the answer and its timing say nothing about which names exist.
//!
//! The running gateway holds the file as [`LiveUsers`]: reread when it changes (or on SIGHUP),
//! so removing a user, or changing a password or a role, takes effect at once. Every token
//! carries its user's [`User::stamp`], which any such change alters. `ddr user` edits the file
//! under a lock, so two runs at once cannot lose each other's change.

use crate::files::{write_atomic, Access};
use argon2::password_hash::rand_core::OsRng;
use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use argon2::Argon2;
use rand::distributions::{Alphanumeric, DistString};
use serde::{Deserialize, Serialize};
pub use shared::api::Role;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;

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
    #[error("cannot lock the users file {path}: {source}")]
    Lock {
        path: PathBuf,
        source: std::io::Error,
    },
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

impl User {
    /// A fingerprint of the user's role and password hash, put in every token issued to them:
    /// a new password (a new salt and hash) or a new role changes it, and so ends their
    /// tokens. A digest, so a token says nothing about the hash (not even its salt).
    pub fn stamp(&self) -> String {
        let mut context = ring::digest::Context::new(&ring::digest::SHA256);
        context.update(self.role.as_str().as_bytes());
        context.update(b"\0");
        context.update(self.hash.as_bytes());
        let digest = context.finish();
        digest.as_ref()[..12]
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }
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

/// A user name as it may go into a log line: control characters and escapes shown escaped
/// (a newline cannot forge a line, an escape sequence cannot reach a terminal), at most 64
/// characters.
pub fn for_log(name: &str) -> String {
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
    pub fn reread(&self) -> Result<Users, UsersError> {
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
    pub fn set_role(&mut self, name: &str, role: Role) -> Result<(), UsersError> {
        let user = self
            .users
            .iter_mut()
            .find(|u| u.name == name)
            .ok_or_else(|| UsersError::Unknown(name.to_owned()))?;
        user.role = role;
        Ok(())
    }

    /// Changes a user's password.
    pub fn set_password(&mut self, name: &str, password: &str) -> Result<(), UsersError> {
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
        self.authenticate(name, password).map(|user| user.role)
    }

    /// The user if the password is right. Same cost and answer for an unknown name.
    pub fn authenticate(&self, name: &str, password: &str) -> Option<&User> {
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

/// Password checks on a few threads of their own, at most one each at a time. argon2id takes
/// ~19 MiB per check; on threads of tokio's blocking pool (up to 512 of them) the allocator
/// keeps such a block per thread, so a login flood would leave hundreds of MiB behind. Here
/// it keeps at most one per checker.
pub struct Checkers {
    general: Pool,
    /// One checker kept for logins from trusted devices (`web::devices`), so a flood of
    /// guesses that keeps the others busy cannot keep the people who belong out.
    trusted: Pool,
}

/// Checker threads fed from one queue, with as many places.
struct Pool {
    slots: Arc<tokio::sync::Semaphore>,
    jobs: std::sync::mpsc::Sender<Box<dyn FnOnce() + Send>>,
}

impl Pool {
    fn start(name: &str, count: usize) -> std::io::Result<Pool> {
        let (jobs, queue) = std::sync::mpsc::channel::<Box<dyn FnOnce() + Send>>();
        let queue = Arc::new(std::sync::Mutex::new(queue));
        for i in 0..count {
            let queue = queue.clone();
            std::thread::Builder::new()
                .name(format!("{name}-{i}"))
                .spawn(move || loop {
                    let job = match queue.lock() {
                        Ok(queue) => queue.recv(),
                        Err(_) => return,
                    };
                    match job {
                        Ok(job) => job(),
                        Err(_) => return,
                    }
                })?;
        }
        Ok(Pool {
            slots: Arc::new(tokio::sync::Semaphore::new(count)),
            jobs,
        })
    }
}

impl Checkers {
    /// `count` checker threads (at least one), and one more for trusted devices.
    pub fn start(count: usize) -> std::io::Result<Checkers> {
        give_big_blocks_back();
        Ok(Checkers {
            general: Pool::start("password-check", count.max(1))?,
            trusted: Pool::start("password-check-trusted", 1)?,
        })
    }

    /// Checks `password` for `name` against `users` once a checker is free, if one is within
    /// `wait`; [`NotChecked`] if none was. A login from a `trusted` device waits for the
    /// trusted checker, or a general one, whichever is free first.
    pub async fn check(
        &self,
        users: Arc<Users>,
        name: String,
        password: String,
        wait: std::time::Duration,
        trusted: bool,
    ) -> Result<Option<User>, NotChecked> {
        let acquire = |pool: &Pool| pool.slots.clone().acquire_owned();
        let (slot, pool) = tokio::time::timeout(wait, async {
            if trusted {
                tokio::select! {
                    slot = acquire(&self.trusted) => (slot, &self.trusted),
                    slot = acquire(&self.general) => (slot, &self.general),
                }
            } else {
                (acquire(&self.general).await, &self.general)
            }
        })
        .await
        .map_err(|_| NotChecked)?;
        let slot = slot.map_err(|_| NotChecked)?;
        let (done, result) = tokio::sync::oneshot::channel();
        let job = Box::new(move || {
            let _slot = slot;
            done.send(users.authenticate(&name, &password).cloned())
                .ok();
        });
        pool.jobs.send(job).map_err(|_| NotChecked)?;
        // The check runs to its end even if this login is given up meanwhile.
        result.await.map_err(|_| NotChecked)
    }
}

/// glibc serves a big block from its heap, and keeps it there after it is freed, once a block of
/// that size has been freed before (its mmap threshold grows with every such free, up to
/// 32 MiB). Each argon2 check's ~19 MiB would so stay resident per thread that ran one: a fixed
/// threshold maps every big block on its own and unmaps it when it is freed.
fn give_big_blocks_back() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets a tuning parameter of the allocator; any value is allowed.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 128 * 1024);
    }
}

/// No checker was free in time (or they are gone): the password was not checked.
#[derive(Debug)]
pub struct NotChecked;

/// Holds the lock on a users file while it is read, changed and written back. The lock is on
/// a file beside it, since the users file itself is replaced whole (renamed over) on save.
pub struct EditLock {
    _file: std::fs::File,
}

impl EditLock {
    /// Waits until no one else edits `path`.
    pub fn take(path: &Path) -> Result<EditLock, UsersError> {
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

/// The users as the running gateway knows them: the file, reread whenever it changes.
pub struct LiveUsers {
    current: watch::Sender<Arc<Users>>,
}

impl LiveUsers {
    pub fn new(users: Users) -> LiveUsers {
        LiveUsers {
            current: watch::Sender::new(Arc::new(users)),
        }
    }

    /// The users now.
    pub fn current(&self) -> Arc<Users> {
        self.current.borrow().clone()
    }

    /// Told of every change, to check open WebSockets again.
    pub fn subscribe(&self) -> watch::Receiver<Arc<Users>> {
        self.current.subscribe()
    }

    /// Rereads the file. A file that cannot be read or parsed keeps the users as they were
    /// (an edit by hand may be half done) and is reported.
    pub fn reload(&self) -> Result<(), UsersError> {
        let fresh = self.current().reread()?;
        self.current.send_if_modified(|users| {
            if users.users == fresh.users {
                return false;
            }
            tracing::info!(users = fresh.users.len(), "the users file changed");
            *users = Arc::new(fresh);
            true
        });
        Ok(())
    }

    fn reload_logged(&self) {
        if let Err(e) = self.reload() {
            tracing::warn!("kept the users as they were: {e}");
        }
    }

    /// Rereads the file whenever it changes (watching its folder, since saving renames a new
    /// file over it) and on SIGHUP, until `stop`.
    pub fn watch(self: Arc<Self>, stop: CancellationToken) {
        let path = self.current().path.clone();
        let folder = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
            _ => PathBuf::from("."),
        };
        let name = path.file_name().map(|n| n.to_owned());
        let (changed, mut changes) = tokio::sync::mpsc::channel::<()>(1);
        let watcher = {
            use notify::Watcher;
            let handler = move |event: notify::Result<notify::Event>| {
                let ours = event.is_ok_and(|event| {
                    event.paths.iter().any(|p| p.file_name() == name.as_deref())
                });
                if ours {
                    // Full: a reload is already due, which will see this change too.
                    changed.try_send(()).ok();
                }
            };
            notify::recommended_watcher(handler).and_then(|mut watcher| {
                watcher.watch(&folder, notify::RecursiveMode::NonRecursive)?;
                Ok(watcher)
            })
        };
        let watcher = match watcher {
            Ok(watcher) => Some(watcher),
            Err(e) => {
                tracing::warn!(folder = %folder.display(), "cannot watch the users file; reload it with SIGHUP: {e}");
                None
            }
        };
        tokio::spawn(async move {
            let _watcher = watcher;
            #[cfg(unix)]
            let mut hangups =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup()).ok();
            loop {
                #[cfg(unix)]
                let hangup = async {
                    match hangups.as_mut() {
                        Some(h) => h.recv().await,
                        None => std::future::pending().await,
                    }
                };
                #[cfg(not(unix))]
                let hangup = std::future::pending::<Option<()>>();
                tokio::select! {
                    _ = stop.cancelled() => break,
                    Some(()) = changes.recv() => {}
                    Some(()) = hangup => tracing::info!("SIGHUP: rereading the users file"),
                }
                let users = self.clone();
                tokio::task::spawn_blocking(move || users.reload_logged())
                    .await
                    .ok();
            }
        });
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
    /// The gateway's data folder, as for `ddr serve` (default: from the configuration).
    #[arg(long, global = true)]
    pub data_dir: Option<PathBuf>,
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
    /// Remove a user; their tokens stop working at once.
    Remove { name: String },
    /// Change a user's role; their tokens stop working at once.
    Role {
        name: String,
        #[arg(long, value_enum)]
        role: RoleArg,
    },
    /// Change a user's password; their tokens stop working at once.
    Password {
        name: String,
        /// Read the password from the first line of standard input.
        #[arg(long)]
        password_stdin: bool,
    },
}

/// A new password: one line from stdin, or asked twice on the terminal.
fn read_password(name: &str, from_stdin: bool) -> anyhow::Result<String> {
    use anyhow::Context;
    if from_stdin || !std::io::IsTerminal::is_terminal(&std::io::stdin()) {
        let mut line = String::new();
        std::io::stdin()
            .read_line(&mut line)
            .context("cannot read the password")?;
        return Ok(line.trim_end_matches(['\r', '\n']).to_owned());
    }
    let first = rpassword::prompt_password(format!("password for {name}: "))
        .context("cannot read the password")?;
    let again = rpassword::prompt_password("again: ").context("cannot read the password")?;
    anyhow::ensure!(first == again, "the passwords differ");
    Ok(first)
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
    let path = match args.users {
        Some(path) => path,
        None => {
            let overrides = crate::config::Overrides {
                data_dir: args.data_dir.clone(),
                ..Default::default()
            };
            crate::config::Config::load(args.config.as_deref(), &overrides)?
                .web
                .users_file
        }
    };
    // Asked before the lock is taken: a prompt must not hold up the gateway or another edit.
    let password = match &args.action {
        Action::Add {
            name,
            password_stdin,
            ..
        }
        | Action::Password {
            name,
            password_stdin,
        } => Some(read_password(name, *password_stdin)?),
        Action::List | Action::Remove { .. } | Action::Role { .. } => None,
    };
    let _lock = EditLock::take(&path)?;
    let mut users = Users::load(&path)?;
    let password = password.unwrap_or_default();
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
        Action::Role { name, role } => {
            users.set_role(&name, role.into())?;
            users.save()?;
            eprintln!("{name} is now {}", Role::from(role).as_str());
        }
        Action::Password { name, .. } => {
            users.set_password(&name, &password)?;
            users.save()?;
            eprintln!("changed the password of {name}");
        }
        Action::Add { name, role, .. } => {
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
