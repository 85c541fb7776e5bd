//! `atmas intent replay`: a predictor run over a recorded trajectory, offline.

use std::path::{Path, PathBuf};

use anyhow::Context;
use atmas_cloud::intent::{Cosine, GoalSet, PredictorKind, PredictorSettings, Replay};

#[derive(Debug, clap::Subcommand)]
pub(crate) enum Intent {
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

pub(crate) fn run(what: Intent) -> anyhow::Result<()> {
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
    let csv = replay(&library, &trajectory, &settings)?;
    match out {
        Some(path) => {
            std::fs::write(&path, csv).with_context(|| format!("writing {}", path.display()))?
        }
        None => print!("{csv}"),
    }
    Ok(())
}

fn replay(
    library: &Path,
    trajectory: &Path,
    settings: &PredictorSettings,
) -> anyhow::Result<String> {
    let goals = GoalSet::from_library(&crate::motion::read_library(library)?)?;
    let text = std::fs::read_to_string(trajectory)
        .with_context(|| format!("reading {}", trajectory.display()))?;
    let samples =
        atmas_proto::table::trajectory(&text).with_context(|| trajectory.display().to_string())?;
    Ok(Replay::run(&goals, &samples, settings).to_csv())
}
