//! `cargo xtask test [ARGS…]`: brings this machine what the test suite needs, saying what it
//! installs, then runs `cargo test --workspace [ARGS…]`.
//!
//! What the suite needs beyond Rust:
//! - Debian's `chromium` and `chromium-driver`, for the console's tests in a real browser;
//! - `ip` (iproute2), for the deployment tests' network namespaces (they need root; without
//!   it they say so and pass over the namespaces);
//! - Node.js with the pinned packages of `tests/foxglove`, which open the recordings with
//!   Foxglove's own MCAP reader.
//!
//! Packages come from apt, as root or through sudo. Nothing already installed is upgraded:
//! the browser tests pass on Debian 12's Chromium 148 and 156 alike.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

use anyhow::{Context, bail};

fn main() -> anyhow::Result<ExitCode> {
    let mut args = std::env::args().skip(1);
    match args.next().as_deref() {
        Some("test") => {
            let root = workspace_root()?;
            set_up(&root)?;
            let rest: Vec<String> = args.collect();
            test(&root, &rest)
        }
        Some("setup") => {
            set_up(&workspace_root()?)?;
            Ok(ExitCode::SUCCESS)
        }
        _ => {
            eprintln!(
                "usage: cargo xtask test [ARGS…]   install what the tests need, then `cargo test --workspace [ARGS…]`\n       cargo xtask setup             install only"
            );
            Ok(ExitCode::from(2))
        }
    }
}

/// The workspace this xtask belongs to: its manifest's parent directory.
fn workspace_root() -> anyhow::Result<PathBuf> {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest
        .parent()
        .map(Path::to_path_buf)
        .context("the xtask crate sits in the workspace")
}

/// A Debian package the tests need, and the file whose presence says it is installed.
struct Need {
    package: &'static str,
    provides: &'static str,
    why: &'static str,
}

const NEEDS: &[Need] = &[
    Need {
        package: "chromium",
        provides: "/usr/bin/chromium",
        why: "the console's tests run in a real headless browser",
    },
    Need {
        package: "chromium-driver",
        provides: "/usr/bin/chromedriver",
        why: "the browser tests drive Chromium through WebDriver",
    },
    Need {
        package: "iproute2",
        provides: "/usr/bin/ip",
        why: "the deployment tests make network namespaces",
    },
    Need {
        package: "nodejs",
        provides: "/usr/bin/node",
        why: "the recording tests open MCAP files with Foxglove's reader",
    },
    Need {
        package: "npm",
        provides: "/usr/bin/npm",
        why: "the Foxglove reader's pinned packages come from npm",
    },
];

fn set_up(root: &Path) -> anyhow::Result<()> {
    let missing: Vec<&Need> = NEEDS
        .iter()
        .filter(|n| !Path::new(n.provides).exists())
        // A Node.js installed elsewhere (nvm, a CI image) serves as well as Debian's.
        .filter(|n| {
            let program = n.provides.rsplit('/').next().unwrap_or(n.provides);
            !(matches!(n.package, "nodejs" | "npm") && on_path(program))
        })
        .collect();
    if !missing.is_empty() {
        for n in &missing {
            eprintln!("xtask: installing {} ({})", n.package, n.why);
        }
        apt_install(&missing.iter().map(|n| n.package).collect::<Vec<_>>())?;
    }
    report_version("chromium", &["--version"]);
    report_version("node", &["--version"]);
    npm_ci(root)
}

/// Whether `program` is found on `PATH`.
fn on_path(program: &str) -> bool {
    std::env::var_os("PATH")
        .is_some_and(|path| std::env::split_paths(&path).any(|dir| dir.join(program).is_file()))
}

fn apt_install(packages: &[&str]) -> anyhow::Result<()> {
    let root = Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0");
    if !root && !on_path("sudo") {
        bail!(
            "the tests need the Debian packages {} and this user can neither install them \
             (not root) nor ask sudo: install them, then run `cargo xtask test` again",
            packages.join(" ")
        );
    }
    let apt = || {
        let mut c = Command::new(if root { "apt-get" } else { "sudo" });
        if !root {
            c.arg("apt-get");
        }
        c.env("DEBIAN_FRONTEND", "noninteractive");
        c
    };
    run(apt().args(["update", "-qq"]))?;
    run(apt().args(["install", "-y", "-qq"]).args(packages))
}

/// Prints `program --version`, so a failing run's log says what it ran with.
fn report_version(program: &str, args: &[&str]) {
    match Command::new(program).args(args).output() {
        Ok(out) => eprintln!("xtask: {}", String::from_utf8_lossy(&out.stdout).trim()),
        Err(e) => eprintln!("xtask: {program}: {e}"),
    }
}

/// The Foxglove reader's packages, exactly as `package-lock.json` pins them, unless they are
/// installed from this very lock file already.
fn npm_ci(root: &Path) -> anyhow::Result<()> {
    let dir = root.join("tests/foxglove");
    let lock = dir.join("package-lock.json");
    let installed = dir.join("node_modules/.package-lock.json");
    let fresh = match (std::fs::metadata(&lock), std::fs::metadata(&installed)) {
        (Ok(l), Ok(i)) => match (l.modified(), i.modified()) {
            (Ok(l), Ok(i)) => i >= l,
            _ => false,
        },
        _ => false,
    };
    if fresh {
        return Ok(());
    }
    eprintln!("xtask: npm ci in tests/foxglove (Foxglove's MCAP reader, pinned)");
    run(Command::new("npm")
        .args(["ci", "--no-audit", "--no-fund", "--prefix"])
        .arg(&dir))
}

fn test(root: &Path, args: &[String]) -> anyhow::Result<ExitCode> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut command = Command::new(cargo);
    // `cargo run` gave this process its package's variables. Build scripts that read one
    // (ring reads CARGO_PKG_NAME) are rerun when it changes, so passed on they would rebuild
    // ring and all above it on every switch between `cargo test` and `cargo xtask test`.
    for (name, _) in std::env::vars_os() {
        let name = name.to_string_lossy();
        if [
            "CARGO_PKG_",
            "CARGO_MANIFEST_",
            "CARGO_BIN_",
            "CARGO_CRATE_",
        ]
        .iter()
        .any(|p| name.starts_with(p))
            || name == "CARGO_PRIMARY_PACKAGE"
        {
            command.env_remove(name.as_ref());
        }
    }
    let status = command
        .current_dir(root)
        .args(["test", "--workspace"])
        .args(args)
        .status()
        .context("running cargo test")?;
    Ok(if status.success() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn run(command: &mut Command) -> anyhow::Result<()> {
    let shown = format!("{command:?}");
    let status = command
        .status()
        .with_context(|| format!("starting {shown}"))?;
    if !status.success() {
        bail!("{shown} failed: {status}");
    }
    Ok(())
}
