//! A mosquitto of a test's own, shared by the device tests and the system tests.

use gateway::testing::mqtt::BrokerAddress;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// How long mosquitto may take to say it is running.
const GUARD: Duration = Duration::from_secs(20);

/// The mosquitto binary, if installed (Debian puts it in /usr/sbin, which may not be on PATH).
pub fn mosquitto_binary() -> Option<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::env::var_os("PATH")
        .map(|path| std::env::split_paths(&path).collect())
        .unwrap_or_default();
    dirs.push(PathBuf::from("/usr/sbin"));
    dirs.into_iter()
        .map(|dir| dir.join("mosquitto"))
        .find(|candidate| candidate.is_file())
}

/// The mosquitto binary for a test that needs one; `None` (with a note) when it is not
/// installed, which fails the test under CI, where it must run.
pub fn mosquitto_or_skip(what: &str) -> Option<PathBuf> {
    let binary = mosquitto_binary();
    if binary.is_none() {
        assert!(
            std::env::var_os("CI").is_none(),
            "mosquitto is not installed, and CI must run {what}"
        );
        eprintln!("skipped {what}: mosquitto is not installed");
    }
    binary
}

/// A mosquitto of the test's own, on a loopback port, with a config file in a temporary folder.
pub struct Mosquitto {
    child: Child,
    dir: PathBuf,
    pub port: u16,
}

impl Mosquitto {
    /// Starts mosquitto, taking anyone, and waits until it says it is running (its log line,
    /// not a delay).
    pub fn start(binary: &Path, port: u16) -> Self {
        Self::start_with(binary, port, |_| "allow_anonymous true\n".to_owned())
    }

    /// Starts mosquitto with the settings `settings` writes for its folder (logins, ACLs).
    pub fn start_with(binary: &Path, port: u16, settings: impl FnOnce(&Path) -> String) -> Self {
        let dir = std::env::temp_dir().join(format!("ddr-mosquitto-{}-{port}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let config = dir.join("mosquitto.conf");
        let settings = settings(&dir);
        std::fs::write(
            &config,
            format!(
                "listener {port} 127.0.0.1\n{settings}persistence false\nlog_dest stderr\nlog_type error\nlog_type warning\nlog_type notice\nlog_type information\n"
            ),
        )
        .unwrap();
        let mut child = Command::new(binary)
            .arg("-c")
            .arg(&config)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let stderr = child.stderr.take().unwrap();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut ready = Some(ready_tx);
            for line in BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                if line.contains("running") {
                    if let Some(ready) = ready.take() {
                        let _ = ready.send(());
                    }
                }
            }
        });
        ready_rx
            .recv_timeout(GUARD)
            .expect("mosquitto did not report running");
        Mosquitto { child, dir, port }
    }

    /// Writes a password file at `path` for `users` (name, password), with mosquitto's own
    /// `mosquitto_passwd`, which hashes them as the broker expects.
    pub fn password_file(path: &Path, users: &[(&str, &str)]) {
        let tool = ["/usr/bin/mosquitto_passwd", "/usr/sbin/mosquitto_passwd"]
            .into_iter()
            .map(PathBuf::from)
            .find(|p| p.is_file())
            .unwrap_or_else(|| PathBuf::from("mosquitto_passwd"));
        for (i, (user, password)) in users.iter().enumerate() {
            let mut command = Command::new(&tool);
            if i == 0 {
                command.arg("-c");
            }
            let status = command
                .arg("-b")
                .arg(path)
                .args([user, password])
                .status()
                .expect("mosquitto_passwd runs");
            assert!(status.success(), "mosquitto_passwd {user}");
        }
    }

    pub fn address(&self) -> BrokerAddress {
        BrokerAddress::parse(&format!("mqtt://127.0.0.1:{}", self.port)).unwrap()
    }
}

impl Drop for Mosquitto {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}
