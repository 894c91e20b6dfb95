//! `cargo xtask`: what plain cargo cannot say in one command.
//!
//! - `console` builds the browser console: the `frontend` crate for wasm32 with the size-tuned
//!   `wasm` profile, bound by wasm-bindgen (as a library, so no CLI has to be installed), then
//!   written with content-hashed names and gzip copies into `static/`, where `ddr serve` serves
//!   it, with the web app manifest, its icons and the service worker (given the build's file
//!   list). `wasm-opt` shrinks the wasm further when one that understands it is on PATH.
//! - `run` builds the console, then runs `ddr` in release with the arguments given.
//! - `layers` reads the gateway's sources and reports its import circles, its public items and
//!   its largest files (see [`layers`]).
//!
//! Both first make sure the active toolchain has the `wasm32-unknown-unknown` target: rustup
//! adds `rust-toolchain.toml`'s targets only when it installs the toolchain itself, so a
//! toolchain that was already there often lacks it.

mod layers;

use anyhow::{bail, Context, Result};
use blake2::{Blake2s256, Digest};
use clap::Parser;
use flate2::{write::GzEncoder, Compression};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};

#[derive(Parser)]
#[command(name = "cargo xtask", about = "Build the console; run the system")]
enum Task {
    /// Build the browser console into a folder the gateway serves.
    Console(ConsoleArgs),
    /// Build the console into static/, then run `ddr` (release) with the arguments that follow.
    Run {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Report a crate's import circles, public items and largest files, from its sources.
    Layers {
        /// The source folder to read.
        #[arg(long, default_value = "gateway/src")]
        src: PathBuf,
        /// How many of the largest files to list.
        #[arg(long, default_value_t = 10)]
        largest: usize,
    },
}

#[derive(Parser)]
struct ConsoleArgs {
    /// Where to write the bundle; files from an earlier build there are replaced.
    #[arg(long, default_value = "static")]
    out: PathBuf,
    /// An unoptimised build, quicker to make and with debug assertions.
    #[arg(long)]
    debug: bool,
    /// Skip wasm-opt even when it is on PATH.
    #[arg(long)]
    no_wasm_opt: bool,
}

/// The target the console compiles to.
const WASM_TARGET: &str = "wasm32-unknown-unknown";

/// Failures are one sentence on stderr (with their causes), never a backtrace.
fn main() -> ExitCode {
    match run(Task::parse()) {
        Ok(code) => code,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(task: Task) -> Result<ExitCode> {
    match task {
        Task::Console(args) => {
            console(&args)?;
            Ok(ExitCode::SUCCESS)
        }
        Task::Layers { src, largest } => {
            let src = if src.is_relative() {
                root().join(src)
            } else {
                src
            };
            layers::report(&layers::read(&src)?, largest);
            Ok(ExitCode::SUCCESS)
        }
        Task::Run { args } => {
            console(&ConsoleArgs {
                out: PathBuf::from("static"),
                debug: false,
                no_wasm_opt: false,
            })?;
            let status = Command::new(cargo())
                .current_dir(root())
                .args([
                    "run",
                    "--release",
                    "--package",
                    "gateway",
                    "--bin",
                    "ddr",
                    "--",
                ])
                .args(&args)
                .status()
                .context("running ddr")?;
            Ok(ExitCode::from(
                status.code().unwrap_or(1).clamp(0, 255) as u8
            ))
        }
    }
}

/// Installs the wasm target with rustup when the active toolchain lacks it.
fn ensure_wasm_target(root: &Path) -> Result<()> {
    if wasm_target_installed(root) {
        return Ok(());
    }
    eprintln!("the toolchain lacks the {WASM_TARGET} target; installing it: rustup target add {WASM_TARGET}");
    let added = Command::new("rustup")
        .current_dir(root)
        .args(["target", "add", WASM_TARGET])
        // Its reason in a few lines, not a backtrace.
        .env_remove("RUST_BACKTRACE")
        .status();
    match added {
        Ok(status) if status.success() && wasm_target_installed(root) => Ok(()),
        Ok(_) => bail!(
            "the console needs the {WASM_TARGET} target and `rustup target add {WASM_TARGET}` \
             could not install it (offline?); install it, then try again"
        ),
        Err(_) => bail!(
            "the console needs the {WASM_TARGET} target, and without rustup it cannot be \
             installed here; add it to your Rust toolchain, then try again"
        ),
    }
}

/// Whether the toolchain cargo builds with has the wasm target's standard library.
fn wasm_target_installed(root: &Path) -> bool {
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let libdir = Command::new(rustc)
        .current_dir(root)
        .args(["--print", "target-libdir", "--target", WASM_TARGET])
        .stderr(Stdio::null())
        .output();
    let Ok(output) = libdir else { return false };
    let dir = PathBuf::from(String::from_utf8_lossy(&output.stdout).trim());
    output.status.success()
        && std::fs::read_dir(dir).is_ok_and(|entries| {
            entries
                .flatten()
                .any(|e| e.file_name().to_string_lossy().starts_with("libcore-"))
        })
}

fn cargo() -> String {
    std::env::var("CARGO").unwrap_or_else(|_| "cargo".into())
}

/// The workspace root, where this crate's folder sits.
fn root() -> PathBuf {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest.parent().unwrap_or(manifest).to_path_buf()
}

fn console(args: &ConsoleArgs) -> Result<()> {
    let root = root();
    let out = if args.out.is_absolute() {
        args.out.clone()
    } else {
        std::env::current_dir()?.join(&args.out)
    };
    let profile = if args.debug { "dev" } else { "wasm" };
    ensure_wasm_target(&root)?;
    let wasm = build_frontend(&root, profile)?;
    let bound = wasm
        .parent()
        .context("the wasm file has a folder")?
        .join("console-bindgen");
    std::fs::create_dir_all(&bound)?;
    let mut bindgen = wasm_bindgen_cli_support::Bindgen::new();
    bindgen
        .input_path(&wasm)
        .out_name("console")
        .typescript(false)
        // The function names are for debuggers; a phone has no use for them.
        .remove_name_section(!args.debug)
        .remove_producers_section(true)
        .web(true)?;
    bindgen
        .generate(&bound)
        .context("wasm-bindgen could not bind the console")?;
    let mut wasm_bytes = std::fs::read(bound.join("console_bg.wasm"))?;
    let js = std::fs::read(bound.join("console.js"))?;
    if !args.debug && !args.no_wasm_opt {
        if let Some(smaller) = wasm_opt(&bound.join("console_bg.wasm")) {
            wasm_bytes = smaller;
        }
    }
    let css = std::fs::read(root.join("frontend/style.css"))?;
    let template = std::fs::read_to_string(root.join("frontend/index.html"))?;

    let app = hash(&[&wasm_bytes, &js]);
    let wasm_name = format!("console-{app}.wasm");
    let js_name = format!("console-{app}.js");
    let css_name = format!("style-{}.css", hash(&[&css]));
    let boot = format!(
        "// Loads the console: the bindings, then the wasm they bind; then keeps its files for\n\
         // when the gateway cannot be reached.\n\
         import init from './{js_name}';\n\
         init({{ module_or_path: new URL('./{wasm_name}', import.meta.url) }});\n\
         if ('serviceWorker' in navigator) {{\n\
         \x20 navigator.serviceWorker.register('/sw.js').catch((e) => console.warn('the console will not open offline:', e));\n\
         }}\n"
    );
    let boot_name = format!("boot-{}.js", hash(&[boot.as_bytes()]));
    let index = index_html(&template, &css_name, &boot_name, &js_name, &wasm_name)?;
    let pwa = root.join("frontend/pwa");
    let manifest = std::fs::read(pwa.join("manifest.webmanifest"))?;
    let icons = ["icon-192.png", "icon-512.png"]
        .map(|name| std::fs::read(pwa.join(name)).map(|bytes| (name, bytes)))
        .into_iter()
        .collect::<std::io::Result<Vec<_>>>()?;
    let shell: Vec<String> = ["", &css_name, &boot_name, &js_name, &wasm_name, MANIFEST]
        .into_iter()
        .chain(icons.iter().map(|(name, _)| *name))
        .map(|name| format!("/{name}"))
        .collect();
    let worker = service_worker(
        &std::fs::read_to_string(pwa.join("sw.js"))?,
        &shell,
        &hash(&[&wasm_bytes, &js, &css, index.as_bytes(), &manifest]),
    )?;

    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    clear_old_bundle(&out)?;
    let mut report = Vec::new();
    for (name, bytes) in [
        (wasm_name.as_str(), wasm_bytes.as_slice()),
        (js_name.as_str(), js.as_slice()),
        (boot_name.as_str(), boot.as_bytes()),
        (css_name.as_str(), css.as_slice()),
        ("index.html", index.as_bytes()),
        (MANIFEST, manifest.as_slice()),
        ("sw.js", worker.as_bytes()),
    ] {
        let gz = write_with_gzip(&out, name, bytes)?;
        report.push((name.to_string(), bytes.len(), gz));
    }
    // Already compressed: no gzip copy.
    for (name, bytes) in &icons {
        std::fs::write(out.join(name), bytes)?;
    }
    let kb = |b: usize| b as f64 / 1024.0;
    for (name, raw, gz) in &report {
        println!(
            "  {name:<40} {:>8.1} KB  {:>7.1} KB gzip",
            kb(*raw),
            kb(*gz)
        );
    }
    let code: usize = report
        .iter()
        .filter(|(n, _, _)| n.ends_with(".wasm") || n.ends_with(".js"))
        .map(|(_, _, gz)| gz)
        .sum();
    println!(
        "console: wasm + JS {:.1} KB gzip, written to {}",
        kb(code),
        out.display()
    );
    Ok(())
}

/// `cargo build` of the console for wasm32; the path of the `.wasm` it made.
fn build_frontend(root: &Path, profile: &str) -> Result<PathBuf> {
    eprintln!("building the console (profile {profile})…");
    let mut child = Command::new(cargo())
        .current_dir(root)
        .args([
            "build",
            "--package",
            "frontend",
            "--lib",
            "--target",
            WASM_TARGET,
            "--profile",
            profile,
            "--message-format",
            "json-render-diagnostics",
        ])
        .stdout(Stdio::piped())
        .spawn()
        .context("running cargo")?;
    let stdout = child.stdout.take().context("cargo's output")?;
    let mut wasm = None;
    for line in BufReader::new(stdout).lines() {
        let line = line?;
        // Artifact lines name the files made; the frontend's cdylib is the `.wasm`.
        if line.contains("\"compiler-artifact\"") && line.contains("\"frontend\"") {
            wasm = wasm_path(&line).or(wasm);
        }
    }
    if !child.wait()?.success() {
        bail!("the console did not build");
    }
    wasm.context("cargo made no frontend.wasm")
}

fn wasm_path(artifact: &str) -> Option<PathBuf> {
    let value: serde_json::Value = serde_json::from_str(artifact).ok()?;
    value["filenames"]
        .as_array()?
        .iter()
        .filter_map(|f| f.as_str())
        .find(|f| f.ends_with(".wasm"))
        .map(PathBuf::from)
}

/// Runs `wasm-opt -Oz` if one is installed and understands this wasm; otherwise `None`, and
/// the bundle keeps the unoptimised file.
fn wasm_opt(input: &Path) -> Option<Vec<u8>> {
    let output = input.with_extension("opt.wasm");
    let result = Command::new("wasm-opt")
        .arg(input)
        .args([
            "-Oz",
            "--enable-bulk-memory",
            "--enable-nontrapping-float-to-int",
            "--enable-sign-ext",
            "--enable-mutable-globals",
            "--enable-reference-types",
            "--enable-multivalue",
        ])
        .arg("-o")
        .arg(&output)
        .stderr(Stdio::null())
        .status();
    match result {
        Ok(status) if status.success() => std::fs::read(&output).ok(),
        Ok(_) => {
            eprintln!("note: wasm-opt could not read this wasm (too old?); kept it as it is");
            None
        }
        Err(_) => None,
    }
}

/// The first 16 hex digits of a BLAKE2s hash of the parts.
fn hash(parts: &[&[u8]]) -> String {
    let mut h = Blake2s256::new();
    for part in parts {
        h.update((part.len() as u64).to_le_bytes());
        h.update(part);
    }
    h.finalize()
        .iter()
        .take(8)
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The page from `frontend/index.html` (which trunk also reads), with trunk's asset links
/// replaced by the hashed files.
fn index_html(template: &str, css: &str, boot: &str, js: &str, wasm: &str) -> Result<String> {
    let mut page = String::new();
    let (mut saw_css, mut saw_rust) = (false, false);
    for line in template.lines() {
        let indent = &line[..line.len() - line.trim_start().len()];
        if line.contains("data-trunk") && line.contains("rel=\"css\"") {
            page.push_str(&format!(
                "{indent}<link rel=\"stylesheet\" href=\"/{css}\">\n"
            ));
            saw_css = true;
        } else if line.contains("data-trunk") && line.contains("rel=\"copy-file\"") {
            // trunk's copies; this build writes those files itself.
        } else if line.contains("data-trunk") && line.contains("rel=\"rust\"") {
            page.push_str(&format!(
                "{indent}<link rel=\"modulepreload\" href=\"/{js}\">\n"
            ));
            page.push_str(&format!(
                "{indent}<link rel=\"preload\" href=\"/{wasm}\" as=\"fetch\" type=\"application/wasm\" crossorigin>\n"
            ));
            page.push_str(&format!(
                "{indent}<script type=\"module\" src=\"/{boot}\"></script>\n"
            ));
            saw_rust = true;
        } else {
            page.push_str(line);
            page.push('\n');
        }
    }
    if !(saw_css && saw_rust) {
        bail!("frontend/index.html lacks trunk's css or rust link");
    }
    Ok(page)
}

/// The web app manifest's name, the same in trunk's build and ours.
const MANIFEST: &str = "manifest.webmanifest";

/// The service worker from its template: the shell's paths and the build's version in place
/// of the markers.
fn service_worker(template: &str, shell: &[String], version: &str) -> Result<String> {
    if !(template.contains("__SHELL__") && template.contains("__VERSION__")) {
        bail!("frontend/pwa/sw.js lacks its __SHELL__ or __VERSION__ marker");
    }
    let list = serde_json::to_string(shell)?;
    Ok(template
        .replace("__SHELL__", &list)
        .replace("__VERSION__", version))
}

/// Removes what an earlier build wrote, leaving anything else in the folder alone.
fn clear_old_bundle(out: &Path) -> Result<()> {
    for entry in std::fs::read_dir(out)? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let ours = ["console-", "boot-", "style-"]
            .iter()
            .any(|p| name.starts_with(p))
            || ["index.html", MANIFEST, "sw.js"]
                .iter()
                .any(|ours| name == *ours || name == format!("{ours}.gz"))
            || (name.starts_with("icon-") && name.ends_with(".png"));
        if ours && entry.file_type()?.is_file() {
            std::fs::remove_file(entry.path())?;
        }
    }
    Ok(())
}

/// Writes `name` and `name.gz` (served to browsers that accept gzip); the gzip size.
fn write_with_gzip(out: &Path, name: &str, bytes: &[u8]) -> Result<usize> {
    std::fs::write(out.join(name), bytes)?;
    let mut gz = GzEncoder::new(Vec::new(), Compression::best());
    gz.write_all(bytes)?;
    let gz = gz.finish()?;
    std::fs::write(out.join(format!("{name}.gz")), &gz)?;
    Ok(gz.len())
}
