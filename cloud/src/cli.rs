//! The motion library and goal prediction from the command line: `atmas motion` against a
//! running cloud (import, export, versions, rollback, over [`LibraryClient`]) or offline on files
//! (learn, rollout), and `atmas intent replay`, a predictor run over a recorded trajectory.
//!
//! The node config file is `atmas-deploy`'s, which builds on this crate, so [`motion`] is told
//! where the running cloud is ([`Remote`]) by the program that reads it.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use atmas_proto::bus::{self, ZenohSettings};
use atmas_proto::keys::Keys;
use atmas_proto::msg::{Basis, GoalId, MotionLibrary};
use atmas_proto::table::trajectory_csv;
use atmas_proto::wire;

use crate::client::LibraryClient;
use crate::intent::{Cosine, GoalSet, PredictorKind, PredictorSettings, Replay};
use crate::library::{self, demos_from_csv, demos_to_csv};

/// How long a command waits for Zenoh to close before it ends anyway.
const CLOSE_TIMEOUT: Duration = Duration::from_secs(1);

/// `atmas motion` commands.
#[derive(Debug, clap::Subcommand)]
pub enum Motion {
    /// Send demonstrations (CSV `demo,goal,t,x,y,z`) to the running cloud.
    Import {
        /// The CSV file.
        file: PathBuf,
        /// Where the running cloud is.
        #[command(flatten)]
        cloud: CloudArgs,
    },
    /// Write every demonstration the running cloud stores as CSV.
    Export {
        /// Output file; standard output when absent.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Where the running cloud is.
        #[command(flatten)]
        cloud: CloudArgs,
    },
    /// List the running cloud's library versions.
    Versions {
        /// Where the running cloud is.
        #[command(flatten)]
        cloud: CloudArgs,
    },
    /// Make a stored library version current again.
    Rollback {
        /// The version.
        version: u64,
        /// Where the running cloud is.
        #[command(flatten)]
        cloud: CloudArgs,
    },
    /// Learn a library from a demonstrations CSV, offline.
    Learn {
        /// Demonstrations, CSV `demo,goal,t,x,y,z`.
        #[arg(long)]
        demos: PathBuf,
        /// Library file to write.
        #[arg(long)]
        out: PathBuf,
        /// How to learn.
        #[command(flatten)]
        dmp: DmpArgs,
    },
    /// Roll out one goal's DMP from a library file to CSV `t,x,y,z`, offline.
    Rollout {
        /// Library file.
        #[arg(long)]
        library: PathBuf,
        /// Goal id.
        #[arg(long)]
        goal: GoalId,
        /// Start `x,y,z`; the learned start when absent.
        #[arg(long, value_parser = parse_point)]
        start: Option<[f64; 3]>,
        /// End `x,y,z`; the learned goal when absent.
        #[arg(long, value_parser = parse_point)]
        end: Option<[f64; 3]>,
        /// Samples.
        #[arg(long, default_value_t = 1000)]
        steps: usize,
        /// Output CSV.
        #[arg(long)]
        out: PathBuf,
    },
}

/// Where the running cloud is.
#[derive(Debug, clap::Args)]
pub struct CloudArgs {
    /// Node config whose `[cloud]` table names the site and task and whose `[zenoh]` table
    /// says how to reach it.
    #[arg(long, short)]
    config: Option<PathBuf>,
}

/// DMP settings for `learn`.
#[derive(Debug, clap::Args)]
pub struct DmpArgs {
    /// Spring constant K.
    #[arg(long, default_value_t = 1050.0)]
    k: f64,
    /// Number of basis functions.
    #[arg(long, default_value_t = 50)]
    basis_count: usize,
    /// Canonical decay α.
    #[arg(long, default_value_t = 4.0)]
    alpha: f64,
    /// Basis shape: gaussian or wendland.
    #[arg(long, default_value = "gaussian", value_parser = parse_basis)]
    basis: Basis,
    /// Samples of each goal's stored rollout.
    #[arg(long, default_value_t = 1000)]
    rollout_steps: usize,
    /// Task name stored in the library.
    #[arg(long, default_value = "pick")]
    task: String,
}

fn parse_point(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|c| c.trim().parse::<f64>().map_err(|e| format!("{c:?}: {e}")))
        .collect::<Result<_, _>>()?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok([*x, *y, *z]),
        _ => Err(format!("{s:?} is not three finite numbers x,y,z")),
    }
}

fn parse_basis(s: &str) -> Result<Basis, String> {
    match s {
        "gaussian" => Ok(Basis::Gaussian),
        "wendland" => Ok(Basis::Wendland),
        other => Err(format!("{other:?} is not gaussian or wendland")),
    }
}

/// `atmas intent` commands.
#[derive(Debug, clap::Subcommand)]
pub enum Intent {
    /// Predict the goal along a `t,x,y,z` trajectory; writes `t,predicted,p_<goal>...`.
    Replay {
        /// Library file (from `atmas motion learn`).
        #[arg(long)]
        library: PathBuf,
        /// Trajectory CSV `t,x,y,z`.
        #[arg(long)]
        trajectory: PathBuf,
        /// Predictor.
        #[arg(long, default_value = "paper", value_parser = str::parse::<PredictorKind>)]
        predictor: PredictorKind,
        /// Window length K.
        #[arg(long, default_value_t = 10)]
        window: usize,
        /// Cosine term on absolute positions (the paper) or on displacements from the start.
        #[arg(long, default_value = "displacement", value_parser = str::parse::<Cosine>)]
        cosine: Cosine,
        /// Output CSV; standard output when absent.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// Where the running cloud is: what the node config file given as `--config` says of it.
#[derive(Debug, Clone)]
pub struct Remote {
    /// How to join its site without hosting.
    pub zenoh: ZenohSettings,
    /// The site.
    pub site: String,
    /// The motion library's task.
    pub task: String,
    /// Whom demonstrations are sent as (`library/<task>/demos/<sender>`): the quota they
    /// count against.
    pub sender: String,
}

/// Runs `what`; a command against the running cloud finds it with `locate`, given the node
/// config file `--config` names (or none).
pub async fn motion<E>(
    what: Motion,
    locate: impl FnOnce(Option<&Path>) -> Result<Remote, E>,
) -> Result<(), Error>
where
    E: std::error::Error + Send + Sync + 'static,
{
    match what {
        Motion::Learn { demos, out, dmp } => learn(&demos, &out, &dmp),
        Motion::Rollout {
            library: file,
            goal,
            start,
            end,
            steps,
            out,
        } => {
            let path = library::rollout(&read_library(&file)?, goal, start, end, steps).map_err(
                |source| Error::Content {
                    path: file.clone(),
                    source,
                },
            )?;
            write(&out, trajectory_csv(&path))
        }
        Motion::Import { file, cloud } => {
            let text = read(&file)?;
            let demos = demos_from_csv(&text).map_err(|source| Error::Content {
                path: file.clone(),
                source,
            })?;
            let mut refused = 0;
            with_cloud(&cloud, locate, async |client| {
                for demo in &demos {
                    match client.store(demo).await {
                        Ok(r) => println!(
                            "{}: stored ({} for goal {})",
                            r.id, r.stored_for_goal, demo.goal
                        ),
                        Err(e @ crate::Error::Unreachable { .. }) => return Err(e),
                        Err(e) => {
                            refused += 1;
                            println!("{}: refused: {e}", demo.id);
                        }
                    }
                }
                Ok(())
            })
            .await?;
            if refused > 0 {
                return Err(Error::Refused {
                    refused,
                    of: demos.len(),
                });
            }
            Ok(())
        }
        Motion::Export { out, cloud } => {
            let set = with_cloud(&cloud, locate, async |client| client.export().await).await?;
            let csv = demos_to_csv(&set.demos);
            match out {
                Some(path) => write(&path, csv)?,
                None => print!("{csv}"),
            }
            Ok(())
        }
        Motion::Versions { cloud } => versions(&cloud, locate, None).await,
        Motion::Rollback { version, cloud } => versions(&cloud, locate, Some(version)).await,
    }
}

async fn versions<E>(
    cloud: &CloudArgs,
    locate: impl FnOnce(Option<&Path>) -> Result<Remote, E>,
    rollback: Option<u64>,
) -> Result<(), Error>
where
    E: std::error::Error + Send + Sync + 'static,
{
    let list = with_cloud(cloud, locate, async |client| {
        client.versions(rollback).await
    })
    .await?;
    println!("version,created_ns,demos,current");
    for v in &list.versions {
        let current = if list.current == Some(v.version) {
            "*"
        } else {
            ""
        };
        println!("{},{},{},{current}", v.version, v.created_ns, v.demos);
    }
    Ok(())
}

fn learn(demos: &Path, out: &Path, args: &DmpArgs) -> Result<(), Error> {
    let text = read(demos)?;
    let demos = demos_from_csv(&text).map_err(|source| Error::Content {
        path: demos.to_owned(),
        source,
    })?;
    let settings = library::LearnSettings {
        dmp: crate::dmp::DmpSettings {
            k: args.k,
            alpha: args.alpha,
            bases: args.basis_count,
            basis: args.basis,
            ..Default::default()
        },
        rollout_steps: args.rollout_steps,
    };
    let started = Instant::now();
    let lib = library::learn(
        &args.task,
        1,
        atmas_proto::time::now_ns(),
        &demos,
        &settings,
    )?;
    let took = started.elapsed();
    write(out, wire::encode(&lib)?)?;
    println!(
        "learned {} goal(s) from {} demonstration(s) in {:.2} ms → {}",
        lib.primitives.len(),
        demos.len(),
        took.as_secs_f64() * 1e3,
        out.display()
    );
    Ok(())
}

/// Runs `call` against the running cloud `args` name, over a session of its own.
async fn with_cloud<T, E>(
    args: &CloudArgs,
    locate: impl FnOnce(Option<&Path>) -> Result<Remote, E>,
    call: impl AsyncFnOnce(&LibraryClient<'_>) -> Result<T, crate::Error>,
) -> Result<T, Error>
where
    E: std::error::Error + Send + Sync + 'static,
{
    let remote = locate(args.config.as_deref()).map_err(|e| Error::Config(Box::new(e)))?;
    let keys = Keys::new(&remote.site)?;
    let session = bus::open(&remote.zenoh).await.map_err(Error::Open)?;
    let result = call(&LibraryClient::new(
        &session,
        keys,
        &remote.task,
        &remote.sender,
    ))
    .await;
    bus::close(&session, CLOSE_TIMEOUT).await;
    Ok(result?)
}

/// Runs `what`.
pub fn intent(what: Intent) -> Result<(), Error> {
    let Intent::Replay {
        library,
        trajectory,
        predictor,
        window,
        cosine,
        out,
    } = what;
    let settings = PredictorSettings {
        kind: predictor,
        window,
        cosine,
        ..PredictorSettings::default()
    };
    settings.validate()?;
    let goals = GoalSet::from_library(&read_library(&library)?)?;
    let text = read(&trajectory)?;
    let samples = atmas_proto::table::trajectory(&text).map_err(|source| Error::Trajectory {
        path: trajectory.clone(),
        source,
    })?;
    let csv = Replay::run(&goals, &samples, &settings).to_csv();
    match out {
        Some(path) => write(&path, csv)?,
        None => print!("{csv}"),
    }
    Ok(())
}

/// Reads a library file (a wire-encoded motion library).
fn read_library(path: &Path) -> Result<MotionLibrary, Error> {
    let bytes = std::fs::read(path).map_err(|source| Error::Read {
        path: path.to_owned(),
        source,
    })?;
    wire::decode(&bytes).map_err(|source| Error::NotALibrary {
        path: path.to_owned(),
        source,
    })
}

fn read(path: &Path) -> Result<String, Error> {
    std::fs::read_to_string(path).map_err(|source| Error::Read {
        path: path.to_owned(),
        source,
    })
}

fn write(path: &Path, contents: impl AsRef<[u8]>) -> Result<(), Error> {
    std::fs::write(path, contents).map_err(|source| Error::Write {
        path: path.to_owned(),
        source,
    })
}

/// Why a command failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be read.
    #[error("reading {path}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A file could not be written.
    #[error("writing {path}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A library file holds no motion library.
    #[error("{path} is not a motion library")]
    NotALibrary {
        /// The file.
        path: PathBuf,
        /// Why not.
        #[source]
        source: atmas_proto::Error,
    },
    /// A demonstrations file, or a library file's DMPs, could not be used.
    #[error("{path}")]
    Content {
        /// The file.
        path: PathBuf,
        /// Why not.
        #[source]
        source: crate::Error,
    },
    /// A trajectory file is not a `t,x,y,z` table.
    #[error("{path}")]
    Trajectory {
        /// The file.
        path: PathBuf,
        /// Why not.
        #[source]
        source: atmas_proto::Error,
    },
    /// Where the running cloud is could not be told.
    #[error(transparent)]
    Config(Box<dyn std::error::Error + Send + Sync>),
    /// The command's Zenoh session could not be opened.
    #[error("opening the zenoh session")]
    Open(#[source] atmas_proto::Error),
    /// Some demonstrations were refused (each is printed, with its reason).
    #[error("{refused} of {of} demonstrations refused")]
    Refused {
        /// How many.
        refused: usize,
        /// Of how many sent.
        of: usize,
    },
    /// Learning, prediction or a call to the cloud failed.
    #[error(transparent)]
    Cloud(#[from] crate::Error),
    /// A key or an encoding failed.
    #[error(transparent)]
    Proto(#[from] atmas_proto::Error),
}
