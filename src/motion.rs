//! `atmas motion`: the motion library from the command line — against a running cloud
//! (import, export, versions, rollback) or offline on files (learn, rollout).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use atmas_cloud::dmp::Dmp;
use atmas_cloud::library::{self, demos_from_csv, demos_to_csv};
use atmas_proto::bus::{self, ZenohSettings};
use atmas_proto::keys::{Keys, Service};
use atmas_proto::msg::{
    Basis, DemoSet, ExportRequest, GoalId, LibraryVersions, MotionLibrary, VersionsRequest,
};
use atmas_proto::table::number;
use atmas_proto::wire::{self, Message};
use zenoh::Session;

use crate::config::ConfigFile;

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
            library,
            goal,
            start,
            end,
            steps,
            out,
        } => rollout(&library, goal, start, end, steps, &out),
        Motion::Import { file, cloud } => {
            let text = std::fs::read_to_string(&file)
                .with_context(|| format!("reading {}", file.display()))?;
            let demos = demos_from_csv(&text).with_context(|| file.display().to_string())?;
            let link = Link::open(&cloud).await?;
            let mut refused = 0;
            for demo in &demos {
                match link.ask(&link.keys.demos_service(&link.task), demo).await {
                    Ok(r) => println!(
                        "{}: stored ({} for goal {})",
                        r.id, r.stored_for_goal, demo.goal
                    ),
                    Err(e) => {
                        refused += 1;
                        println!("{}: refused: {e}", demo.id);
                    }
                }
            }
            link.close().await;
            if refused > 0 {
                bail!("{refused} of {} demonstrations refused", demos.len());
            }
            Ok(())
        }
        Motion::Export { out, cloud } => {
            let link = Link::open(&cloud).await?;
            let set: DemoSet = link
                .ask(&link.keys.export_service(&link.task), &ExportRequest {})
                .await?;
            link.close().await;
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
    let link = Link::open(cloud).await?;
    let list: LibraryVersions = link
        .ask(
            &link.keys.versions_service(&link.task),
            &VersionsRequest { rollback },
        )
        .await?;
    link.close().await;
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

fn rollout(
    library: &Path,
    goal: GoalId,
    start: Option<[f64; 3]>,
    end: Option<[f64; 3]>,
    steps: usize,
    out: &Path,
) -> anyhow::Result<()> {
    let lib = read_library(library)?;
    let primitive = lib
        .primitives
        .iter()
        .find(|p| p.goal == goal)
        .with_context(|| {
            let have: Vec<String> = lib.primitives.iter().map(|p| p.goal.to_string()).collect();
            format!("no goal {goal} in the library (it has {})", have.join(", "))
        })?;
    if steps < 2 {
        bail!("--steps must be at least 2");
    }
    let dmp = Dmp::from_params(primitive.dmp.clone())?;
    let start = start.unwrap_or(primitive.dmp.x0);
    let end = end.unwrap_or(primitive.dmp.goal);
    let path = dmp.rollout(start, end, steps);
    let tau = primitive.dmp.tau;
    let mut csv = String::from("t,x,y,z\n");
    for (i, p) in path.iter().enumerate() {
        let t = tau * i as f64 / (steps - 1) as f64;
        let [x, y, z] = p.map(number);
        csv += &format!("{},{x},{y},{z}\n", number(t));
    }
    std::fs::write(out, csv).with_context(|| format!("writing {}", out.display()))?;
    Ok(())
}

/// A short-lived session to the running cloud.
struct Link {
    session: Session,
    keys: Keys,
    task: String,
}

/// How long a command keeps trying to reach the cloud.
const REACH: Duration = Duration::from_secs(10);

impl Link {
    async fn open(args: &CloudArgs) -> anyhow::Result<Self> {
        let file = ConfigFile::load(args.config.as_deref())?;
        let mut settings = file.zenoh(atmas_proto::msg::NodeKind::Cloud);
        if settings.config_file.is_none() {
            // A command joins, it does not host: no fixed listening port, connect to the nodes.
            let defaults = ZenohSettings::loopback(atmas_proto::msg::NodeKind::Cloud);
            if settings == defaults {
                settings.connect = defaults
                    .listen
                    .into_iter()
                    .chain(defaults.connect)
                    .collect();
            }
            settings.listen.clear();
        }
        let session = bus::open(&settings)
            .await
            .context("opening the zenoh session")?;
        Ok(Self {
            session,
            keys: Keys::new(&file.cloud.site)?,
            task: file.cloud.task.clone(),
        })
    }

    /// Queries `key`, retrying while the session is still finding the cloud.
    async fn ask<Req: Message, Rep: Message>(
        &self,
        key: &Service<Req, Rep>,
        req: &Req,
    ) -> anyhow::Result<Rep> {
        let deadline = Instant::now() + REACH;
        loop {
            match bus::query(&self.session, key, req, Duration::from_secs(2)).await {
                Err(atmas_proto::Error::NoReply { .. }) if Instant::now() < deadline => {
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
                Err(atmas_proto::Error::NoReply { .. }) => {
                    bail!("no cloud answered on {key} within {REACH:?}; is `atmas cloud` running?")
                }
                other => return Ok(other?),
            }
        }
    }

    async fn close(self) {
        bus::close(&self.session, crate::CLOSE_TIMEOUT).await;
    }
}
