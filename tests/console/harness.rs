//! The processes behind a browser test: the console's bundle, built once; `ddr serve` with its
//! users; chromedriver. Each is killed with the test, pass or fail.

use crate::support;
use std::io::{BufRead, BufReader, Write};
use std::net::SocketAddr;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;

pub const CHROMIUM: &str = "/usr/bin/chromium";
const CHROMEDRIVER: &str = "/usr/bin/chromedriver";

/// A user of the console, as `ddr user add` makes them.
#[derive(Clone, Copy)]
pub struct User {
    pub name: &'static str,
    pub role: &'static str,
    pub password: &'static str,
}

/// The operator: may start and stop.
pub const OLGA: User = User {
    name: "olga",
    role: "operator",
    password: "olga-secret-1",
};

/// The viewer: watches only.
pub const VIC: User = User {
    name: "vic",
    role: "viewer",
    password: "vic-secret-1",
};

/// Whether Chromium and chromedriver are installed (CI must have them); says so when not.
pub fn chromium_here() -> bool {
    let here = Path::new(CHROMIUM).exists() && Path::new(CHROMEDRIVER).exists();
    if !here {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must install chromium and chromium-driver"
        );
        eprintln!(
            "skipped: install chromium and chromium-driver to run the console's browser test"
        );
    }
    here
}

/// A child process that is killed with the test, pass or fail, and with it every process of
/// its group when it leads one (chromedriver's browsers: killed alone, it would leave them
/// running after a test that failed before closing its browser).
pub struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        if let Ok(pid) = i32::try_from(self.0.id()) {
            // Only a group it leads: `kill(-pid)` fails harmlessly for one it does not.
            unsafe { libc::kill(-pid, libc::SIGKILL) };
        }
        self.0.kill().ok();
        self.0.wait().ok();
    }
}

pub fn target_dir() -> PathBuf {
    // CARGO_TARGET_TMPDIR is `<target>/tmp`.
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
    tmp.parent().unwrap_or(tmp).to_path_buf()
}

/// The console, built once for every test here.
///
/// `DDR_CONSOLE_BUNDLE` names a bundle `cargo xtask console --out DIR` built already (as
/// `.ci/run` does before the tests, in the target folder the tests build in, so the xtask's
/// dependencies are built once); without it the test builds its own.
pub fn bundle() -> PathBuf {
    static BUILT: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    BUILT
        .get_or_init(|| {
            if let Some(built) = std::env::var_os("DDR_CONSOLE_BUNDLE").map(PathBuf::from) {
                assert!(
                    built.join("index.html").is_file(),
                    "DDR_CONSOLE_BUNDLE={} holds no built console",
                    built.display()
                );
                return built;
            }
            let out = support::temp_dir("console-bundle");
            build_console(&out);
            out
        })
        .clone()
}

/// Builds the console with `cargo xtask console` into `out`. The nested cargo gets a target
/// folder of its own so it never waits on the one running tests.
fn build_console(out: &Path) {
    let cargo = option_env!("CARGO").unwrap_or("cargo");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let status = Command::new(cargo)
        .current_dir(&root)
        .env("CARGO_TARGET_DIR", target_dir().join("console-build"))
        .args([
            "run",
            "--quiet",
            "--package",
            "xtask",
            "--",
            "console",
            "--out",
        ])
        .arg(out)
        .status()
        .expect("cargo runs");
    assert!(status.success(), "cargo xtask console failed");
    assert!(out.join("index.html").is_file());
}

/// A `ddr serve` serving the console; dropping it stops it.
pub struct Gateway {
    _serve: Killed,
    pub addr: SocketAddr,
}

impl Gateway {
    /// `ddr user add` for each user, then `ddr serve` in `dir` on `listen`, with `env` on top
    /// of the defaults.
    pub fn start(dir: &Path, listen: &str, users: &[User], env: &[(&str, &str)]) -> Gateway {
        let ddr = env!("CARGO_BIN_EXE_ddr");
        for user in users {
            let mut add = Command::new(ddr)
                .current_dir(dir)
                .args([
                    "user",
                    "add",
                    user.name,
                    "--role",
                    user.role,
                    "--password-stdin",
                ])
                .stdin(Stdio::piped())
                .spawn()
                .expect("ddr user add runs");
            let mut stdin = add.stdin.take().expect("stdin");
            writeln!(stdin, "{}", user.password).expect("password written");
            drop(stdin);
            assert!(add.wait().expect("ddr user add ends").success());
        }
        let mut serve = Command::new(ddr)
            .current_dir(dir)
            .args(["serve", "--time-scale", "4", "--listen", listen])
            .env("DDR_MQTT__EMBEDDED_LISTEN", "127.0.0.1:0")
            .env("DDR_WEB__STATIC_DIR", bundle())
            .env("NO_COLOR", "1")
            .env("RUST_LOG", "info,rumqttd=off")
            .envs(env.iter().copied())
            .stderr(Stdio::piped())
            .spawn()
            .expect("ddr serve runs");
        let stderr = serve.stderr.take().expect("stderr");
        let mut file = std::fs::File::create(dir.join("ddr.log")).ok();
        let address = support::follow_serve_log(stderr, move |line| {
            if let Some(f) = file.as_mut() {
                writeln!(f, "{line}").ok();
            }
        });
        let addr = address
            .recv_timeout(support::PATIENCE)
            .expect("ddr serve reports its address");
        Gateway {
            _serve: Killed(serve),
            addr: addr.parse().expect("an address"),
        }
    }

    /// Where a browser finds the console.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }
}

/// A chromedriver on a free port, and its address.
pub fn start_chromedriver() -> (Killed, String) {
    let port = support::free_port();
    // A group of its own, so the browsers it starts go with it (see `Killed`).
    let mut child = Command::new(CHROMEDRIVER)
        .process_group(0)
        .arg(format!("--port={port}"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("chromedriver runs");
    let stdout = child.stdout.take().expect("stdout");
    let (ready, started) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if line.contains("started successfully") {
                ready.send(()).ok();
            }
        }
    });
    started
        .recv_timeout(support::PATIENCE)
        .expect("chromedriver starts");
    (Killed(child), format!("http://127.0.0.1:{port}"))
}
