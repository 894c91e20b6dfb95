//! A PostgreSQL of a test's own (Debian's, 15 or later): a new cluster in a temporary folder,
//! on a free loopback port, trusting local logins. PostgreSQL refuses to run as root, so as
//! root (CI) it runs as the `postgres` user, which owns its folder. Self-contained, so the
//! soak of the fleet uses it too.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// How long the server may take to take connections.
const READY_WITHIN: Duration = Duration::from_secs(60);

/// The folder of PostgreSQL's programs, if installed: Debian's newest under
/// /usr/lib/postgresql, else `initdb` on PATH.
pub fn postgres_binaries() -> Option<PathBuf> {
    let mut versions: Vec<(u32, PathBuf)> = std::fs::read_dir("/usr/lib/postgresql")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|entry| {
            let version = entry.file_name().to_str()?.parse().ok()?;
            let bin = entry.path().join("bin");
            bin.join("postgres").is_file().then_some((version, bin))
        })
        .collect();
    versions.sort();
    if let Some((_, bin)) = versions.pop() {
        return Some(bin);
    }
    std::env::var_os("PATH")
        .map(|path| std::env::split_paths(&path).collect::<Vec<_>>())
        .unwrap_or_default()
        .into_iter()
        .find(|dir| dir.join("initdb").is_file() && dir.join("postgres").is_file())
}

/// PostgreSQL's programs for a test that needs them; `None` (with a note) when not installed,
/// which fails the test under CI, where it must run.
pub fn postgres_or_skip(what: &str) -> Option<PathBuf> {
    let binaries = postgres_binaries();
    if binaries.is_none() {
        assert!(
            std::env::var_os("CI").is_none(),
            "PostgreSQL is not installed, and CI must run {what}"
        );
        eprintln!("skipped {what}: PostgreSQL is not installed");
    }
    binaries
}

/// The user and group ids to run PostgreSQL as: the `postgres` user's when this process is
/// root, else none (it runs as we do).
fn unprivileged() -> Option<(u32, u32)> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return None;
    }
    let id = |flag: &str| -> u32 {
        let out = Command::new("id")
            .args([flag, "postgres"])
            .output()
            .expect("id runs");
        assert!(
            out.status.success(),
            "running as root, PostgreSQL needs the user postgres"
        );
        String::from_utf8_lossy(&out.stdout).trim().parse().unwrap()
    };
    Some((id("-u"), id("-g")))
}

/// A server of the test's own; dropped, it is stopped and its folder removed.
pub struct Postgres {
    bin: PathBuf,
    dir: PathBuf,
    user: Option<(u32, u32)>,
    child: Option<Child>,
    pub port: u16,
}

impl Postgres {
    /// Makes a cluster with a database `ddr` and starts it.
    pub async fn start(bin: &Path) -> Postgres {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map(|a| a.port())
            .expect("a free port");
        let dir = std::env::temp_dir().join(format!("ddr-postgres-{}-{port}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let user = unprivileged();
        if let Some((uid, gid)) = user {
            std::os::unix::fs::chown(&dir, Some(uid), Some(gid)).unwrap();
        }
        let mut postgres = Postgres {
            bin: bin.to_owned(),
            dir,
            user,
            child: None,
            port,
        };
        let data = postgres.data();
        let status = postgres
            .command("initdb")
            .arg("-D")
            .arg(&data)
            .args(["-U", "ddr", "--auth=trust", "-E", "UTF8", "--no-sync"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .expect("initdb runs");
        assert!(status.success(), "initdb");
        postgres.go_on().await;
        let (client, connection) =
            tokio_postgres::connect(&postgres.url_of("postgres"), tokio_postgres::NoTls)
                .await
                .unwrap();
        tokio::spawn(connection);
        client.batch_execute("CREATE DATABASE ddr").await.unwrap();
        postgres
    }

    fn data(&self) -> PathBuf {
        self.dir.join("data")
    }

    /// `program` of PostgreSQL's, run as the unprivileged user when we are root.
    fn command(&self, program: &str) -> Command {
        let binary = self.bin.join(program);
        match self.user {
            Some((uid, gid)) => {
                let mut command = Command::new("setpriv");
                command
                    .arg(format!("--reuid={uid}"))
                    .arg(format!("--regid={gid}"))
                    .arg("--clear-groups")
                    .arg("--")
                    .arg(binary);
                command
            }
            None => Command::new(binary),
        }
    }

    /// Starts the server (again) on its folder and port, and waits until it takes connections.
    pub async fn go_on(&mut self) {
        assert!(self.child.is_none(), "the server is running");
        let log = std::fs::File::create(self.dir.join("server.log")).unwrap();
        let child = self
            .command("postgres")
            .arg("-D")
            .arg(self.data())
            .arg("-p")
            .arg(self.port.to_string())
            .args(["-c", "listen_addresses=127.0.0.1", "-c", "fsync=off"])
            .arg("-c")
            .arg(format!("unix_socket_directories={}", self.dir.display()))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("postgres runs");
        self.child = Some(child);
        let url = self.url_of("postgres");
        let ready = async {
            while tokio_postgres::connect(&url, tokio_postgres::NoTls)
                .await
                .is_err()
            {
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        };
        tokio::time::timeout(READY_WITHIN, ready)
            .await
            .expect("PostgreSQL takes connections");
    }

    /// Stops the server as a crash would (every process at once, no checkpoint): what was
    /// committed stays, what was under way is lost.
    pub fn crash(&mut self) {
        let Some(mut child) = self.child.take() else {
            return;
        };
        let _ = self
            .command("pg_ctl")
            .arg("-D")
            .arg(self.data())
            .args(["stop", "-m", "immediate", "-w"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
        let _ = child.kill();
        let _ = child.wait();
    }

    /// The URL of the database `ddr`.
    pub fn url(&self) -> String {
        self.url_of("ddr")
    }

    fn url_of(&self, database: &str) -> String {
        format!(
            "postgres://ddr@127.0.0.1:{}/{database}?connect_timeout=5",
            self.port
        )
    }

    /// A client of the database `ddr`.
    pub async fn client(&self) -> tokio_postgres::Client {
        let (client, connection) = tokio_postgres::connect(&self.url(), tokio_postgres::NoTls)
            .await
            .unwrap();
        tokio::spawn(connection);
        client
    }
}

impl Drop for Postgres {
    fn drop(&mut self) {
        self.crash();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}
