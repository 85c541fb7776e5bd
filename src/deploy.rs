//! `atmas deploy certs`: a site's CA, one certificate per machine, and each machine's configs
//! ([`atmas_deploy`] makes them); and the site over its life, in the directory it wrote.

use std::path::{Path, PathBuf};

use atmas_deploy::{Expiry, RobotDriver, Site, SiteDir, Spec};

#[derive(Debug, clap::Subcommand)]
pub(crate) enum Deploy {
    /// Make a site's CA, a certificate per machine, and each machine's `atmas.toml` and
    /// `zenoh.json5` with its access control.
    Certs(CertsArgs),
    /// A new key and certificate for one machine, from the site's CA; nothing else changes.
    Reissue {
        #[command(flatten)]
        site: SiteArg,
        /// The machine, by its directory (`robot-panda-1`, `station-s1`, `cloud`...).
        machine: String,
        /// Days the new certificate is valid (by default the site's `--days`).
        #[arg(long)]
        days: Option<u32>,
    },
    /// Stop letting a machine's certificate in: its name leaves the routers' access control,
    /// for good. Copy the files it prints to their machines and restart those nodes.
    Revoke {
        #[command(flatten)]
        site: SiteArg,
        /// The machine, by its directory (`station-s1`, `robot-panda-2`, `admin`...).
        machine: String,
    },
    /// Add a robot: its directory, with a certificate from the site's CA, and the configs
    /// that change with it (the cloud's access control).
    AddRobot {
        #[command(flatten)]
        site: SiteArg,
        /// The robot's name.
        robot: String,
        /// Where its rmw_zenohd is, for a `--driver ros2` site (as `--ros2-connect`).
        #[arg(long)]
        ros2_connect: Option<String>,
    },
    /// Add an operator station, `name=robot` (a bare name drives the first robot).
    AddStation {
        #[command(flatten)]
        site: SiteArg,
        /// The station, `name=robot`.
        station: String,
    },
    /// List every certificate with its expiry; fails if one in use has expired.
    Check {
        #[command(flatten)]
        site: SiteArg,
    },
}

#[derive(Debug, Clone, clap::Args)]
pub(crate) struct SiteArg {
    /// The site's directory, as `atmas deploy certs --out` wrote it (with `ca/`).
    #[arg(long = "site-dir")]
    dir: PathBuf,
}

#[derive(Debug, Clone, clap::Args)]
pub(crate) struct CertsArgs {
    /// The site's name (the first part of every key).
    #[arg(long)]
    site: String,
    /// The robots, comma-separated.
    #[arg(long, value_delimiter = ',', required = true)]
    robots: Vec<String>,
    /// The operator stations, comma-separated, each `name=robot` (a bare name drives the
    /// first robot).
    #[arg(long, value_delimiter = ',', required = true)]
    stations: Vec<String>,
    /// The name or IP address robots and stations reach the cloud at (repeatable; the first
    /// is the one they connect to, all go into the cloud's certificate).
    #[arg(long = "cloud-address", default_value = "cloud.example")]
    cloud_addresses: Vec<String>,
    /// Where robots keep their e-stop latch and the cloud its store, on those machines.
    #[arg(long, default_value = "/var/lib/atmas")]
    state_dir: PathBuf,
    /// What the robots drive: `sim`, or `ros2` (a real arm under ros2_control, through the
    /// robot machine's rmw_zenohd, whose config `robot-pc-<r>/` gets).
    #[arg(long, default_value = "sim", value_parser = ["sim", "ros2"])]
    driver: String,
    /// Where a robot's rmw_zenohd is, `robot=endpoint` (repeatable; a bare endpoint is the
    /// first robot's): `quic/<robot machine>:7447` on another machine; by default the edge's
    /// own machine, `tcp/127.0.0.1:7447`.
    #[arg(long = "ros2-connect")]
    ros2_connect: Vec<String>,
    /// Days the machines' certificates are valid (the CA's: ten times as long).
    #[arg(long, default_value_t = 365)]
    days: u32,
    /// The directory to write; must not exist yet (nothing is overwritten).
    #[arg(long)]
    out: PathBuf,
}

pub(crate) fn run(what: Deploy) -> anyhow::Result<()> {
    match what {
        Deploy::Certs(args) => {
            let site = Site::new(&Spec {
                site: args.site,
                robots: args.robots,
                stations: args.stations,
                cloud_addresses: args.cloud_addresses,
                state_dir: args.state_dir,
                driver: if args.driver == "ros2" {
                    RobotDriver::Ros2
                } else {
                    RobotDriver::Sim
                },
                ros2_connect: args.ros2_connect,
                revoked: Vec::new(),
            })?;
            site.write(&args.out, args.days)?;
            for (dir, command) in site.commands(&args.out) {
                println!("{dir:<24} {command}");
            }
            Ok(())
        }
        Deploy::Reissue {
            site,
            machine,
            days,
        } => {
            let dir = SiteDir::open(&site.dir)?;
            dir.reissue(&machine, days)?;
            println!(
                "{machine}: new key.pem and cert.pem in {}; copy both to the machine (key.pem \
                 owned by the user atmas) and restart its node",
                site.dir.join(&machine).display()
            );
            Ok(())
        }
        Deploy::Revoke { site, machine } => {
            let mut dir = SiteDir::open(&site.dir)?;
            let changed = dir.revoke(&machine)?;
            println!("{machine} revoked; copy to their machines and restart their nodes:");
            print_files(&site.dir, &changed);
            Ok(())
        }
        Deploy::AddRobot {
            site,
            robot,
            ros2_connect,
        } => {
            let mut dir = SiteDir::open(&site.dir)?;
            let written = dir.add_robot(&robot, ros2_connect.as_deref())?;
            println!("robot {robot} added; copy to their machines and restart their nodes:");
            print_files(&site.dir, &written);
            Ok(())
        }
        Deploy::AddStation { site, station } => {
            let mut dir = SiteDir::open(&site.dir)?;
            let written = dir.add_station(&station)?;
            println!("station {station} added; copy to their machines and restart their nodes:");
            print_files(&site.dir, &written);
            Ok(())
        }
        Deploy::Check { site } => {
            let dir = SiteDir::open(&site.dir)?;
            let all = dir.check()?;
            let mut failed = 0;
            for c in &all {
                let flag = match (c.revoked, c.signed_by_ca, c.expiry) {
                    (true, _, _) => "revoked",
                    (false, false, _) => "NOT SIGNED BY THE SITE'S CA",
                    (false, true, Expiry::Expired) => "EXPIRED",
                    (false, true, Expiry::Expiring) => "expiring: reissue it",
                    (false, true, Expiry::Valid) => "ok",
                };
                if c.fails() {
                    failed += 1;
                }
                println!(
                    "{:<24} {:<36} {} {:>6} days  {flag}",
                    c.machine,
                    c.subject,
                    c.not_after.date(),
                    c.days_left
                );
            }
            anyhow::ensure!(failed == 0, "{failed} certificate(s) of the site fail");
            Ok(())
        }
    }
}

/// The files a change wrote, as paths in the site's directory: the machine's directory is
/// the first part, which says where each goes.
fn print_files(dir: &Path, files: &[PathBuf]) {
    for f in files {
        println!("  {}", f.strip_prefix(dir).unwrap_or(f).display());
    }
}
