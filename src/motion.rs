//! `atmas motion`: the motion library from the command line — against a running cloud
//! (import, export, versions, rollback) or offline on files (learn, rollout).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use atmas_cloud::client::LibraryClient;
use atmas_cloud::library::{self, demos_from_csv, demos_to_csv};
use atmas_proto::bus;
use atmas_proto::keys::Keys;
use atmas_proto::msg::{Basis, GoalId, MotionLibrary, NodeKind};
use atmas_proto::table::trajectory_csv;
use atmas_proto::wire;

use atmas_deploy::ConfigFile;

#[derive(Debug, clap::Subcommand)]
pub(crate) enum Motion {
    /// Send demonstrations (CSV `demo,goal,t,x,y,z`) to the running cloud.
    Import {
        /// The CSV file.
        file: PathBuf,
        #[command(flatten)]
        cloud: CloudArgs,
    },
    /// Write every demonstration the running cloud stores as CSV.
    Export {
        /// Output file; standard output when absent.
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        cloud: CloudArgs,
    },
    /// List the running cloud's library versions.
    Versions {
        #[command(flatten)]
        cloud: CloudArgs,
    },
    /// Make a stored library version current again.
    Rollback {
        /// The version.
        version: u64,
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
pub(crate) struct CloudArgs {
    /// Node config whose `[cloud]` table names the site and task and whose `[zenoh]` table
    /// says how to reach it.
    #[arg(long, short)]
    config: Option<PathBuf>,
}

/// DMP settings for `learn`.
#[derive(Debug, clap::Args)]
pub(crate) struct DmpArgs {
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

/// Reads a library file (a wire-encoded motion library).
pub(crate) fn read_library(path: &Path) -> anyhow::Result<MotionLibrary> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    wire::decode(&bytes).with_context(|| format!("{} is not a motion library", path.display()))
}

pub(crate) async fn run(what: Motion) -> anyhow::Result<()> {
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
            let path = library::rollout(&read_library(&file)?, goal, start, end, steps)
                .with_context(|| file.display().to_string())?;
            std::fs::write(&out, trajectory_csv(&path))
                .with_context(|| format!("writing {}", out.display()))
        }
        Motion::Import { file, cloud } => {
            let text = std::fs::read_to_string(&file)
                .with_context(|| format!("reading {}", file.display()))?;
            let demos = demos_from_csv(&text).with_context(|| file.display().to_string())?;
            let mut refused = 0;
            with_cloud(&cloud, async |client| {
                for demo in &demos {
                    match client.store(demo).await {
                        Ok(r) => println!(
                            "{}: stored ({} for goal {})",
                            r.id, r.stored_for_goal, demo.goal
                        ),
                        Err(e @ atmas_cloud::Error::Unreachable { .. }) => return Err(e),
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
                bail!("{refused} of {} demonstrations refused", demos.len());
            }
            Ok(())
        }
        Motion::Export { out, cloud } => {
            let set = with_cloud(&cloud, async |client| client.export().await).await?;
            let csv = demos_to_csv(&set.demos);
            match out {
                Some(path) => std::fs::write(&path, csv)
                    .with_context(|| format!("writing {}", path.display()))?,
                None => print!("{csv}"),
            }
            Ok(())
        }
        Motion::Versions { cloud } => versions(&cloud, None).await,
        Motion::Rollback { version, cloud } => versions(&cloud, Some(version)).await,
    }
}

async fn versions(cloud: &CloudArgs, rollback: Option<u64>) -> anyhow::Result<()> {
    let list = with_cloud(cloud, async |client| client.versions(rollback).await).await?;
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

fn learn(demos: &Path, out: &Path, args: &DmpArgs) -> anyhow::Result<()> {
    let text =
        std::fs::read_to_string(demos).with_context(|| format!("reading {}", demos.display()))?;
    let demos = demos_from_csv(&text).with_context(|| demos.display().to_string())?;
    let settings = library::LearnSettings {
        dmp: atmas_cloud::dmp::DmpSettings {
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
    std::fs::write(out, wire::encode(&lib)?)
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "learned {} goal(s) from {} demonstration(s) in {:.2} ms → {}",
        lib.primitives.len(),
        demos.len(),
        took.as_secs_f64() * 1e3,
        out.display()
    );
    Ok(())
}

/// Runs `call` against the running cloud `args` names, over a session of its own.
async fn with_cloud<T>(
    args: &CloudArgs,
    call: impl AsyncFnOnce(&LibraryClient<'_>) -> Result<T, atmas_cloud::Error>,
) -> anyhow::Result<T> {
    let file = ConfigFile::load(args.config.as_deref())?;
    let keys = Keys::new(&file.cloud.site)?;
    let session = bus::open(&file.joining(NodeKind::Cloud))
        .await
        .context("opening the zenoh session")?;
    let result = call(&LibraryClient::new(&session, keys, &file.cloud.task)).await;
    bus::close(&session, crate::CLOSE_TIMEOUT).await;
    Ok(result?)
}
