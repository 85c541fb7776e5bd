//! Each node machine's systemd unit, `atmas-<machine>.service`: its node run as the
//! unprivileged user `atmas` from the installed binary and the machine's directory installed
//! under [`INSTALL_DIR`], restarted when it fails.

use std::fmt::Write as _;
use std::path::Path;

use crate::{Machine, Role, Site};

/// Where a machine's directory is installed, as `/etc/atmas/<machine>/`: the path its unit
/// names its config by.
pub const INSTALL_DIR: &str = "/etc/atmas";

/// Where the `atmas` binary is installed, the one its unit runs.
pub const INSTALLED_BINARY: &str = "/usr/local/bin/atmas";

/// The unit's file name for the machine in `dir`.
pub(crate) fn file_name(dir: &str) -> String {
    format!("atmas-{dir}.service")
}

impl Site {
    /// The unit of a machine that runs a node for as long as it is up: the cloud, a robot, a
    /// station. The admin's commands and the recorder's recordings are run when wanted.
    pub(crate) fn unit(&self, m: &Machine) -> Option<String> {
        let what = match m.role {
            Role::Cloud => "cloud server",
            Role::Robot(_) => "edge (robot)",
            Role::Station { .. } => "operator station",
            Role::Admin | Role::Recorder => return None,
        };
        let config = Path::new(INSTALL_DIR).join(&m.dir).join("atmas.toml");
        let command = m.command(&config);
        let args = command.strip_prefix("atmas ").unwrap_or(&command);
        let mut t = String::new();
        let _ = writeln!(
            t,
            "# {file}: made by `atmas deploy certs`. Install the machine's directory as\n\
             # {INSTALL_DIR}/{dir}/ (root's, but key.pem the user atmas's) and atmas as\n\
             # {INSTALLED_BINARY}, then copy this file into /etc/systemd/system.",
            file = file_name(&m.dir),
            dir = m.dir,
        );
        let _ = writeln!(
            t,
            "\n[Unit]\nDescription=ATMAS {what} {dir}, site {site}\n\
             Wants=network-online.target\nAfter=network-online.target",
            dir = m.dir,
            site = self.keys.site(),
        );
        let _ = writeln!(
            t,
            "\n[Service]\nType=exec\nUser=atmas\nGroup=atmas\n\
             ExecStart={INSTALLED_BINARY} {args}\n\
             Restart=on-failure\nRestartSec=2"
        );
        if matches!(m.role, Role::Cloud | Role::Robot(_)) {
            // The edge's e-stop latch and the cloud's store: the one place either writes.
            let state = self.state_dir.display().to_string();
            if let Some(under) = state.strip_prefix("/var/lib/") {
                let _ = writeln!(t, "StateDirectory={under}\nStateDirectoryMode=0700");
            }
            let _ = writeln!(t, "ReadWritePaths={state}");
        }
        if let Role::Robot(_) = m.role {
            // The control loop's FIFO priority and its locked memory (`[edge]
            // realtime_priority`, `lock_memory`): without them it runs, late, and says so.
            let _ = writeln!(
                t,
                "LimitRTPRIO={}\nLimitMEMLOCK=infinity",
                atmas_edge::EdgeConfig::default().realtime_priority
            );
        }
        let _ = writeln!(
            t,
            "NoNewPrivileges=yes\nProtectSystem=strict\nProtectHome=yes\nPrivateTmp=yes\n\
             ProtectKernelTunables=yes\nProtectKernelModules=yes\nProtectControlGroups=yes\n\
             RestrictSUIDSGID=yes\nLockPersonality=yes\n\
             RestrictAddressFamilies=AF_INET AF_INET6 AF_UNIX AF_NETLINK"
        );
        let _ = writeln!(t, "\n[Install]\nWantedBy=multi-user.target");
        Some(t)
    }
}
