//! `atmas snapshot`: the operator's composited view now, as a PNG (the paper's Fig. 3).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use atmas_operator::SnapshotOptions;
use atmas_proto::bus;
use atmas_proto::keys::Keys;
use atmas_proto::msg::{Eye, Method, NodeKind};

use atmas_deploy::ConfigFile;

/// Which eyes go into the picture.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum Eyes {
    Left,
    Right,
    Both,
}

#[derive(Debug, clap::Args)]
pub(crate) struct SnapshotArgs {
    /// The PNG to write.
    #[arg(long)]
    out: PathBuf,
    /// TOML config file: its `[operator]` site and robot and its `[zenoh]` table.
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Which eyes.
    #[arg(long, value_enum, default_value = "both")]
    eyes: Eyes,
    /// Without markers (the FTW view).
    #[arg(long)]
    plain: bool,
    /// Seconds to wait for the frames, the prediction and the plan.
    #[arg(long, default_value_t = 10.0)]
    wait: f64,
}

pub(crate) async fn run(args: SnapshotArgs) -> anyhow::Result<()> {
    let file = ConfigFile::load(args.config.as_deref())?;
    let robot = &file.operator.robot;
    let keys = Keys::new(&file.operator.site)?;
    let options = SnapshotOptions {
        eyes: match args.eyes {
            Eyes::Left => vec![Eye::Left],
            Eyes::Right => vec![Eye::Right],
            Eyes::Both => vec![Eye::Left, Eye::Right],
        },
        method: if args.plain { Method::Ftw } else { Method::Ftm },
        wait: Duration::try_from_secs_f64(args.wait)
            .with_context(|| format!("--wait {} is not a number of seconds", args.wait))?,
    };
    let session = bus::open(&file.zenoh(NodeKind::Operator))
        .await
        .context("opening the zenoh session")?;
    let taken = atmas_operator::snapshot(&session, &keys, robot, &options).await;
    bus::close(&session, crate::CLOSE_TIMEOUT).await;
    let taken = taken?;
    std::fs::write(&args.out, taken.image.encode_png()?)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "{}: {}×{} px, {}",
        args.out.display(),
        taken.image.width,
        taken.image.height,
        if taken.markers {
            "with markers"
        } else {
            "no markers (no path yet, or --plain)"
        }
    );
    Ok(())
}
