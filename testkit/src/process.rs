//! An `atmas` subcommand as a child process: started, watched line by line on its standard
//! output, stopped with SIGINT as Ctrl-C stops it, and killed if the test ends first.

use std::ffi::OsStr;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// A signal [`Process::signal`] sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Signal {
    /// Ctrl-C: a clean stop.
    Interrupt,
    /// Suspends the process where it stands.
    Stop,
    /// Resumes a stopped process.
    Continue,
}

impl Signal {
    fn number(self) -> libc::c_int {
        match self {
            Signal::Interrupt => libc::SIGINT,
            Signal::Stop => libc::SIGSTOP,
            Signal::Continue => libc::SIGCONT,
        }
    }
}

/// Sends `signal` to process `pid`.
// libc rather than nix: nix turns on libc features the workspace does not use, and every
// crate above libc (zenoh, tokio) would be built twice over.
#[allow(unsafe_code)]
fn send(pid: u32, signal: Signal) -> std::io::Result<()> {
    let pid = libc::pid_t::try_from(pid).map_err(std::io::Error::other)?;
    // SAFETY: kill(2) takes plain integers and touches no memory of this process.
    match unsafe { libc::kill(pid, signal.number()) } {
        0 => Ok(()),
        _ => Err(std::io::Error::last_os_error()),
    }
}

/// A running child whose standard output is read line by line and whose standard error goes
/// to a log file; killed (and its log printed) if dropped while it still runs.
#[derive(Debug)]
pub struct Process {
    name: String,
    child: Child,
    lines: mpsc::Receiver<String>,
    seen: Vec<String>,
    log: PathBuf,
}

impl Process {
    /// Starts `program` with `args` and `RUST_LOG=log_filter`, its standard error written to
    /// `log`. Panics if it cannot start: a test cannot go on without it.
    pub fn start<S: AsRef<OsStr>>(
        program: impl AsRef<OsStr>,
        args: &[S],
        log_filter: &str,
        log: PathBuf,
    ) -> Self {
        let name = args
            .first()
            .map(|a| a.as_ref().to_string_lossy().into_owned())
            .unwrap_or_default();
        let stderr = std::fs::File::create(&log)
            .unwrap_or_else(|e| panic!("creating the log {}: {e}", log.display()));
        let mut child = Command::new(program)
            .args(args)
            .env("RUST_LOG", log_filter)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        let stdout = child.stdout.take().expect("stdout is piped");
        let (tx, lines) = mpsc::channel();
        // A thread of its own so a child that prints a lot never blocks on a full pipe.
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    return;
                }
            }
        });
        Self {
            name,
            child,
            lines,
            seen: Vec::new(),
            log,
        }
    }

    /// The subcommand (the first argument) the child runs.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The child's process id.
    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// Reads lines until `pick` takes one, or panics after `patience` naming `what`, or as soon
    /// as the child exits.
    pub async fn until<T>(
        &mut self,
        what: &str,
        patience: Duration,
        mut pick: impl FnMut(&str) -> Option<T>,
    ) -> T {
        let deadline = Instant::now() + patience;
        loop {
            while let Ok(line) = self.lines.try_recv() {
                let picked = pick(&line);
                self.seen.push(line);
                if let Some(v) = picked {
                    return v;
                }
            }
            if let Ok(Some(exit)) = self.child.try_wait() {
                panic!(
                    "{} exited ({exit}) before {what}: {}",
                    self.name,
                    self.log()
                );
            }
            assert!(
                Instant::now() < deadline,
                "timed out waiting for {what}: {}",
                self.log()
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// Sends `signal` to the child.
    pub fn signal(&self, signal: Signal) {
        send(self.child.id(), signal)
            .unwrap_or_else(|e| panic!("sending {signal:?} to {}: {e}", self.name));
    }

    /// Sends SIGINT, requires a clean exit within `patience`, and returns how long it took.
    pub fn interrupt(&mut self, patience: Duration) -> Duration {
        let sent = Instant::now();
        self.signal(Signal::Interrupt);
        let exit = self.wait(patience, "stop on SIGINT");
        assert!(
            exit.success(),
            "{} exited with {exit} on SIGINT: {}",
            self.name,
            self.log()
        );
        sent.elapsed()
    }

    /// Kills the child (SIGKILL) and reaps it.
    pub fn kill(&mut self) {
        self.child
            .kill()
            .unwrap_or_else(|e| panic!("killing {}: {e}", self.name));
        let _ = self.child.wait();
    }

    /// Waits up to `patience` for the child to exit on its own, killing it and panicking with
    /// `what` it failed to do after that.
    pub fn wait(&mut self, patience: Duration, what: &str) -> ExitStatus {
        let deadline = Instant::now() + patience;
        loop {
            match self.child.try_wait() {
                Ok(Some(status)) => return status,
                Ok(None) if Instant::now() > deadline => {
                    let _ = self.child.kill();
                    let _ = self.child.wait();
                    panic!("{} did not {what}: {}", self.name, self.log());
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(10)),
                Err(e) => panic!("waiting for {}: {e}", self.name),
            }
        }
    }

    /// Everything the child printed on its standard output; once it has exited, all of it.
    pub fn stdout(&mut self) -> String {
        if matches!(self.child.try_wait(), Ok(Some(_))) {
            // The pipe closes with the child: the reader thread ends and the channel with it.
            self.seen.extend(self.lines.iter());
        } else {
            self.seen.extend(self.lines.try_iter());
        }
        self.seen.join("\n")
    }

    /// What the child wrote to its standard error so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
            eprintln!("--- {} log ---\n{}", self.name, self.log());
        }
    }
}
