//! `atmas study`: a study with simulated participants, and the paper's report of any study
//! ([`atmas_study`] does the work).

use std::path::PathBuf;
use std::time::Instant;

use atmas_study::{Report, Simulation, StudyDir};

#[derive(Debug, clap::Subcommand)]
pub(crate) enum Study {
    /// Run simulated participants through the study's schedule, all at once on one bus of
    /// their own (headless), into a study directory; an interrupted study resumes.
    Simulate {
        /// How many participants.
        #[arg(long, default_value_t = 7)]
        participants: u32,
        /// The study's seed: the same seed gives the same participants and schedules.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Trials of each method per participant.
        #[arg(long, default_value_t = 5)]
        trials_per_method: u32,
        /// A trial not done by then fails, s.
        #[arg(long, default_value_t = 60.0)]
        time_limit: f64,
        /// The study directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Analyse a study (simulated or with people): trials.csv, report.json, table1.md and
    /// report.md.
    Report {
        /// The study directory.
        dir: PathBuf,
        /// Where to write the report; `<dir>/report` when absent.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

pub(crate) async fn run(what: Study) -> anyhow::Result<()> {
    match what {
        Study::Simulate {
            participants,
            seed,
            trials_per_method,
            time_limit,
            out,
        } => {
            let simulation = Simulation {
                participants,
                trials_per_method,
                time_limit_s: time_limit,
                ..Simulation::paper(seed)
            };
            simulation.validate()?;
            let info = simulation.info();
            let dir = StudyDir::create(&out, &info)?;
            for p in &info.participants {
                println!("participant {} seed {}", p.id, p.seed);
            }
            let started = Instant::now();
            let ran = simulation
                .run_alone(&dir, |row| {
                    if let Ok(line) = serde_json::to_string(row) {
                        println!("{line}");
                    }
                })
                .await?;
            println!(
                "{ran} trials in {:.0} s into {}; `atmas study report {}` analyses them",
                started.elapsed().as_secs_f64(),
                out.display(),
                out.display()
            );
            Ok(())
        }
        Study::Report { dir, out } => {
            let study = StudyDir::open(&dir)?;
            let rows = study.trials()?;
            let report = Report::new(&study.info()?, &rows)?;
            let out = out.unwrap_or_else(|| dir.join("report"));
            let figures = atmas_study::draw_all(&study, &report, &rows, &out)?;
            report.write(&rows, &figures, &out)?;
            print!("{}", report.markdown(&figures));
            println!("\nwritten to {}", out.display());
            Ok(())
        }
    }
}
