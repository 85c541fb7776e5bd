//! `atmas fk` and `atmas ik`: the robot kinematics of the edge crate, from the command line.

use std::path::PathBuf;

use anyhow::Context;
use atmas_edge::{Chain, PANDA_BASE, PANDA_HAND};

/// Which chain of which robot.
#[derive(Debug, clap::Args)]
pub(crate) struct ChainArgs {
    /// URDF file; the shipped Franka Emika Panda if omitted.
    #[arg(long)]
    urdf: Option<PathBuf>,
    /// Base link of the chain.
    #[arg(long, default_value = PANDA_BASE)]
    base: String,
    /// Tip link of the chain.
    #[arg(long, default_value = PANDA_HAND)]
    tip: String,
}

impl ChainArgs {
    fn load(&self) -> anyhow::Result<Chain> {
        let chain = match &self.urdf {
            Some(path) => Chain::from_urdf_file(path, &self.base, &self.tip),
            None => Chain::from_urdf(atmas_edge::SHIPPED_PANDA, &self.base, &self.tip),
        };
        chain.with_context(|| format!("loading the chain {} → {}", self.base, self.tip))
    }
}

/// Arguments of `atmas fk`.
#[derive(Debug, clap::Args)]
pub(crate) struct Fk {
    #[command(flatten)]
    chain: ChainArgs,
    /// Joint positions (rad for revolute, m for prismatic), base first, comma-separated.
    // The whole list is one value before it is split, so `-0.5,0.2` is no number and only
    // hyphen values let a negative first joint through as `--joints -0.5,…`.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        required = true
    )]
    joints: Vec<f64>,
}

/// `atmas ik` commands.
#[derive(Debug, clap::Subcommand)]
pub(crate) enum Ik {
    /// The TRAC-IK protocol: random joint configurations within limits, the target is the tip
    /// pose of each, solved for the full pose from the mid-range configuration; prints the
    /// solve rate and the time per solve, failures included.
    Bench {
        #[command(flatten)]
        chain: ChainArgs,
        #[command(flatten)]
        run: atmas_bench::ik::Ik,
    },
}

pub(crate) fn fk(args: Fk) -> anyhow::Result<()> {
    let chain = args.chain.load()?;
    let pose = chain.forward(&args.joints)?;
    let p = pose.translation.vector;
    let q = pose.rotation.coords;
    println!("position (m) x y z: {:.9} {:.9} {:.9}", p.x, p.y, p.z);
    println!(
        "quaternion x y z w: {:.9} {:.9} {:.9} {:.9}",
        q.x, q.y, q.z, q.w
    );
    Ok(())
}

pub(crate) fn ik(what: Ik) -> anyhow::Result<()> {
    match what {
        Ik::Bench { chain, run } => Ok(atmas_bench::ik::run(chain.load()?, &run)?),
    }
}
