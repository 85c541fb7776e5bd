//! A site over its life, from the directory `atmas deploy certs` wrote: a machine's key and
//! certificate reissued, a machine revoked, robots and stations added, every certificate's
//! expiry checked.
//!
//! The directory's `site.toml` keeps what the site is made of; every change is made to it,
//! and the configs are generated from it anew. Only the files whose generated text changed
//! are written, so a machine untouched by a change keeps its files (and any edit made to
//! them), and the paths returned say which machines need theirs copied over again.

use std::path::{Path, PathBuf};

use x509_parser::prelude::{FromDer as _, X509Certificate};

use crate::{Authority, Error, Site, Spec, create_dir, replace_file, revocable, validity};

/// The site's spec, in its directory.
const SITE_FILE: &str = "site.toml";

/// A certificate expiring within this many days is flagged.
pub const EXPIRING_DAYS: i64 = 30;

/// `site.toml`: the spec and the machines' certificates' life.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct SiteFile {
    /// Days a machine's certificate is valid, when issued.
    days: u32,
    #[serde(flatten)]
    spec: Spec,
}

/// `site.toml`'s text for `spec`.
pub(crate) fn site_toml(spec: &Spec, days: u32) -> Result<String, toml::ser::Error> {
    let body = toml::to_string(&SiteFile {
        days,
        spec: spec.clone(),
    })?;
    Ok(format!(
        "# What site {site} is made of: `atmas deploy reissue`, `revoke`, `add-robot`,\n\
         # `add-station` and `check` read it, and the first three change it. Edit it through them.\n\
         {body}",
        site = spec.site
    ))
}

/// Writes `out/site.toml`.
pub(crate) fn save(out: &Path, spec: &Spec, days: u32) -> Result<(), Error> {
    let path = out.join(SITE_FILE);
    let text = site_toml(spec, days).map_err(|e| Error::SiteFile {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    replace_file(&path, &text, false)
}

/// A site's directory as `atmas deploy certs` wrote it (with its CA's key): what changes
/// the site is made in.
#[derive(Debug)]
pub struct SiteDir {
    dir: PathBuf,
    site: Site,
    days: u32,
}

impl SiteDir {
    /// The site in `dir`, from its `site.toml`.
    pub fn open(dir: &Path) -> Result<Self, Error> {
        let path = dir.join(SITE_FILE);
        let text = std::fs::read_to_string(&path).map_err(|source| Error::Read {
            path: path.clone(),
            source,
        })?;
        let file: SiteFile = toml::from_str(&text).map_err(|e| Error::SiteFile {
            path,
            reason: e.to_string(),
        })?;
        Ok(Self {
            dir: dir.to_owned(),
            site: Site::new(&file.spec)?,
            days: file.days,
        })
    }

    /// The site as it is now.
    pub fn site(&self) -> &Site {
        &self.site
    }

    /// Days a machine's certificate is valid when (re)issued.
    pub fn days(&self) -> u32 {
        self.days
    }

    /// Every machine with a certificate, by directory.
    pub fn machines(&self) -> Vec<String> {
        self.site
            .identities()
            .into_iter()
            .map(|id| id.dir)
            .collect()
    }

    /// A new key and certificate for `machine` (its directory's name), signed by the site's
    /// CA and valid for `days` (the site's, when `None`), written over its `key.pem` and
    /// `cert.pem`. Nothing else changes: the access control goes by the certificate's name,
    /// which is the same.
    pub fn reissue(&self, machine: &str, days: Option<u32>) -> Result<(), Error> {
        let id = self
            .site
            .identities()
            .into_iter()
            .find(|id| id.dir == machine)
            .ok_or_else(|| self.unknown(machine))?;
        if self.site.is_revoked(machine) {
            return Err(Error::Revoked(machine.to_owned()));
        }
        let ca = Authority::load(&self.dir.join("ca"))?;
        let (not_before, not_after) = validity(days.unwrap_or(self.days));
        let (cert, key) = ca.sign(&id, not_before, not_after)?;
        let dir = self.dir.join(machine);
        // The key first: a certificate without its key is refused at once, a key without
        // its certificate would look like the old certificate's.
        replace_file(&dir.join("key.pem"), &key, true)?;
        replace_file(&dir.join("cert.pem"), &cert, false)
    }

    /// Revokes `machine`: the access control of every router that admitted its certificate
    /// (the cloud's; a robot's ROS 2 machine's, for that robot) no longer names it, and the
    /// site keeps it revoked. Returns the files that changed, to copy to their machines
    /// (each router reads its access control when it starts).
    pub fn revoke(&mut self, machine: &str) -> Result<Vec<PathBuf>, Error> {
        if !self.machines().iter().any(|m| m == machine) {
            return Err(self.unknown(machine));
        }
        revocable(machine)?;
        if self.site.is_revoked(machine) {
            return Err(Error::Revoked(machine.to_owned()));
        }
        let mut spec = self.site.spec().clone();
        spec.revoked.push(machine.to_owned());
        self.change(spec)
    }

    /// Adds robot `robot`, its ROS 2 router at `ros2_connect` as `--ros2-connect` gives it
    /// (for `--driver ros2` sites; none: on its own machine). Returns the files written:
    /// the new machines' directories' and the configs that changed with them.
    pub fn add_robot(
        &mut self,
        robot: &str,
        ros2_connect: Option<&str>,
    ) -> Result<Vec<PathBuf>, Error> {
        self.refuse_revoked(&format!("robot-{robot}"))?;
        let mut spec = self.site.spec().clone();
        spec.robots.push(robot.to_owned());
        if let Some(endpoint) = ros2_connect {
            spec.ros2_connect.push(format!("{robot}={endpoint}"));
        }
        self.change(spec)
    }

    /// Adds station `station`, `name=robot` (a bare name drives the first robot), as
    /// `--stations` gives them. Returns the files written.
    pub fn add_station(&mut self, station: &str) -> Result<Vec<PathBuf>, Error> {
        let name = station.split_once('=').map_or(station, |(name, _)| name);
        self.refuse_revoked(&format!("station-{name}"))?;
        let mut spec = self.site.spec().clone();
        spec.stations.push(station.to_owned());
        self.change(spec)
    }

    fn refuse_revoked(&self, dir: &str) -> Result<(), Error> {
        if self.site.is_revoked(dir) {
            return Err(Error::Revoked(dir.to_owned()));
        }
        Ok(())
    }

    fn unknown(&self, machine: &str) -> Error {
        Error::UnknownMachine {
            machine: machine.to_owned(),
            known: self.machines(),
        }
    }

    /// Makes the site `spec`: keys and certificates for its new machines, and every config
    /// whose text is not what it was; the spec is saved last, once all of it is written.
    fn change(&mut self, spec: Spec) -> Result<Vec<PathBuf>, Error> {
        let new = Site::new(&spec)?;
        let old = self.site.identities();
        let added: Vec<_> = new
            .identities()
            .into_iter()
            .filter(|id| !old.iter().any(|o| o.dir == id.dir))
            .collect();
        let mut written = Vec::new();
        if !added.is_empty() {
            let ca = Authority::load(&self.dir.join("ca"))?;
            for id in &added {
                ca.issue(&self.dir, id, self.days)?;
                for file in ["ca.pem", "cert.pem", "key.pem"] {
                    written.push(self.dir.join(&id.dir).join(file));
                }
            }
        }
        let before = self.site.files();
        for (path, text) in new.files() {
            if before.iter().any(|(p, t)| *p == path && *t == text) {
                continue;
            }
            let path = self.dir.join(path);
            if let Some(parent) = path.parent() {
                create_dir(parent)?;
            }
            replace_file(&path, &text, false)?;
            written.push(path);
        }
        save(&self.dir, &spec, self.days)?;
        self.site = new;
        Ok(written)
    }

    /// Every certificate of the site, the CA's first, with its expiry as of now.
    pub fn check(&self) -> Result<Vec<CertificateStatus>, Error> {
        self.check_at(time::OffsetDateTime::now_utc())
    }

    /// Every certificate of the site, the CA's first, with its expiry as of `now`, and
    /// whether the site's CA signed it.
    pub fn check_at(&self, now: time::OffsetDateTime) -> Result<Vec<CertificateStatus>, Error> {
        let ca_path = self.dir.join("ca").join("ca.pem");
        let ca_der = pem_der(&ca_path)?;
        let ca = parse(&ca_path, &ca_der)?;
        let own = ca.verify_signature(None).is_ok();
        let mut all = vec![CertificateStatus::new("ca", &ca, now, own, false)];
        for machine in self.machines() {
            let path = self.dir.join(&machine).join("cert.pem");
            let der = pem_der(&path)?;
            let cert = parse(&path, &der)?;
            let signed = cert.verify_signature(Some(ca.public_key())).is_ok();
            let revoked = self.site.is_revoked(&machine);
            all.push(CertificateStatus::new(
                &machine, &cert, now, signed, revoked,
            ));
        }
        Ok(all)
    }
}

fn pem_der(path: &Path) -> Result<Vec<u8>, Error> {
    let bytes = std::fs::read(path).map_err(|source| Error::Read {
        path: path.to_owned(),
        source,
    })?;
    let (_, pem) = x509_parser::pem::parse_x509_pem(&bytes).map_err(|e| Error::BadCertificate {
        path: path.to_owned(),
        reason: format!("not a PEM certificate: {e}"),
    })?;
    Ok(pem.contents)
}

fn parse<'a>(path: &Path, der: &'a [u8]) -> Result<X509Certificate<'a>, Error> {
    X509Certificate::from_der(der)
        .map(|(_, cert)| cert)
        .map_err(|e| Error::BadCertificate {
            path: path.to_owned(),
            reason: format!("not an X.509 certificate: {e}"),
        })
}

/// How near a certificate is to its end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Expiry {
    /// Valid for more than [`EXPIRING_DAYS`].
    Valid,
    /// Valid, for [`EXPIRING_DAYS`] or fewer: reissue it.
    Expiring,
    /// Past its end: every link with it is refused (or closed).
    Expired,
}

/// One certificate of a site, as `atmas deploy check` reports it.
#[derive(Debug, Clone)]
pub struct CertificateStatus {
    /// Its machine's directory (`ca` for the CA).
    pub machine: String,
    /// Its subject, as `CN=…`.
    pub subject: String,
    /// When it ends.
    pub not_after: time::OffsetDateTime,
    /// Whole days from now to its end, negative once past.
    pub days_left: i64,
    /// How near its end is.
    pub expiry: Expiry,
    /// Whether the site's CA signed it (the CA: whether it is its own).
    pub signed_by_ca: bool,
    /// Whether the site revoked it (then its expiry does not matter).
    pub revoked: bool,
}

impl CertificateStatus {
    fn new(
        machine: &str,
        cert: &X509Certificate<'_>,
        now: time::OffsetDateTime,
        signed_by_ca: bool,
        revoked: bool,
    ) -> Self {
        let not_after = cert.validity().not_after.to_datetime();
        let days_left = (not_after - now).whole_days();
        let expiry = if not_after <= now {
            Expiry::Expired
        } else if days_left <= EXPIRING_DAYS {
            Expiry::Expiring
        } else {
            Expiry::Valid
        };
        Self {
            machine: machine.to_owned(),
            subject: cert.subject().to_string(),
            not_after,
            days_left,
            expiry,
            signed_by_ca,
            revoked,
        }
    }

    /// Whether the site cannot run on it: a certificate in use that is past its end, or not
    /// the site CA's.
    pub fn fails(&self) -> bool {
        !self.revoked && (self.expiry == Expiry::Expired || !self.signed_by_ca)
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::os::unix::fs::PermissionsExt as _;

    use serde_json::Value;

    use super::*;
    use crate::{Identity, RobotDriver};

    fn spec() -> Spec {
        Spec {
            site: "store-17".into(),
            robots: vec!["panda-1".into(), "panda-2".into()],
            stations: vec!["s1=panda-1".into(), "s2=panda-2".into()],
            cloud_addresses: vec!["10.0.0.1".into()],
            state_dir: "/var/lib/atmas".into(),
            driver: RobotDriver::Sim,
            ros2_connect: Vec::new(),
            revoked: Vec::new(),
        }
    }

    /// A site written to a fresh directory, and that directory.
    fn written(spec: &Spec, days: u32) -> (tempfile::TempDir, PathBuf) {
        let tmp = tempfile::tempdir().expect("a directory");
        let out = tmp.path().join("site");
        Site::new(spec)
            .expect("a valid site")
            .write(&out, days)
            .expect("written");
        (tmp, out)
    }

    /// Every file under `dir`, by its path there, with its bytes.
    fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
        fn walk(root: &Path, dir: &Path, into: &mut BTreeMap<PathBuf, Vec<u8>>) {
            for entry in std::fs::read_dir(dir).expect("readable") {
                let path = entry.expect("an entry").path();
                if path.is_dir() {
                    walk(root, &path, into);
                } else {
                    let rel = path.strip_prefix(root).expect("under root").to_owned();
                    into.insert(rel, std::fs::read(&path).expect("readable"));
                }
            }
        }
        let mut files = BTreeMap::new();
        walk(dir, dir, &mut files);
        files
    }

    /// The files that differ between two snapshots, or are in one only.
    fn changed(
        before: &BTreeMap<PathBuf, Vec<u8>>,
        after: &BTreeMap<PathBuf, Vec<u8>>,
    ) -> Vec<String> {
        let mut paths: Vec<_> = before.keys().chain(after.keys()).collect();
        paths.sort();
        paths.dedup();
        paths
            .into_iter()
            .filter(|p| before.get(*p) != after.get(*p))
            .map(|p| p.display().to_string())
            .collect()
    }

    fn mode(path: &Path) -> u32 {
        std::fs::metadata(path)
            .expect("exists")
            .permissions()
            .mode()
            & 0o777
    }

    fn cert(path: &Path) -> Vec<u8> {
        pem_der(path).expect("a PEM certificate")
    }

    /// Whether the certificate at `path` is signed by the CA's in `ca`.
    fn signed_by(path: &Path, ca: &Path) -> bool {
        let ca_der = cert(ca);
        let ca = parse(ca, &ca_der).expect("the CA");
        let der = cert(path);
        let c = parse(path, &der).expect("a certificate");
        c.verify_signature(Some(ca.public_key())).is_ok()
    }

    fn subject(path: &Path) -> String {
        let der = cert(path);
        parse(path, &der)
            .expect("a certificate")
            .subject()
            .to_string()
    }

    /// The JSON of a generated JSON5 file, past its comment lines.
    fn json(path: &Path) -> Value {
        let text = std::fs::read_to_string(path).expect("readable");
        let body: Vec<&str> = text.lines().filter(|l| !l.starts_with("//")).collect();
        serde_json::from_str(&body.join("\n")).expect("JSON")
    }

    /// The common names the cloud's router lets in, and the ids of its rules.
    fn cloud_acl(out: &Path) -> (Vec<String>, Vec<String>) {
        let acl = json(&out.join("cloud/zenoh.json5"))["access_control"].clone();
        let strings = |list: &str, field: &str| -> Vec<String> {
            acl[list]
                .as_array()
                .expect("a list")
                .iter()
                .flat_map(|e| match &e[field] {
                    Value::Array(a) => a.clone(),
                    v => vec![v.clone()],
                })
                .filter_map(|v| v.as_str().map(str::to_owned))
                .collect()
        };
        let policies = strings("policies", "subjects");
        let names = strings("subjects", "cert_common_names");
        assert_eq!(
            policies.len(),
            names.len(),
            "a policy per subject: {policies:?} {names:?}"
        );
        (names, strings("rules", "id"))
    }

    #[test]
    fn reissuing_a_machine_changes_its_key_and_certificate_alone() {
        let (_tmp, out) = written(&spec(), 365);
        let before = snapshot(&out);
        let site = SiteDir::open(&out).expect("the site");
        assert_eq!(
            site.site().spec(),
            &spec(),
            "site.toml keeps the spec whole"
        );
        site.reissue("robot-panda-1", None).expect("reissued");
        let after = snapshot(&out);
        assert_eq!(
            changed(&before, &after),
            ["robot-panda-1/cert.pem", "robot-panda-1/key.pem"]
        );
        let dir = out.join("robot-panda-1");
        assert_eq!(mode(&dir.join("key.pem")), 0o600);
        assert!(signed_by(&dir.join("cert.pem"), &out.join("ca/ca.pem")));
        assert_eq!(subject(&dir.join("cert.pem")), "CN=robot-panda-1.store-17");
        // The new key is the new certificate's: rcgen reads it back to the same public key.
        let key = rcgen::KeyPair::from_pem(
            &std::fs::read_to_string(dir.join("key.pem")).expect("the key"),
        )
        .expect("a key");
        let der = cert(&dir.join("cert.pem"));
        let c = parse(&dir.join("cert.pem"), &der).expect("a certificate");
        assert_eq!(
            key.public_key_raw(),
            &*c.public_key().subject_public_key.data
        );

        let err = site
            .reissue("robot-panda-9", None)
            .expect_err("no such robot");
        match &err {
            Error::UnknownMachine { machine, known } => {
                assert_eq!(machine, "robot-panda-9");
                for m in ["cloud", "robot-panda-1", "station-s2", "admin", "recorder"] {
                    assert!(known.iter().any(|k| k == m), "{m} in {known:?}");
                }
            }
            other => panic!("{other}"),
        }
        assert!(err.to_string().contains("robot-panda-1"), "{err}");
    }

    #[test]
    fn a_revoked_machine_leaves_the_routers_access_control_and_stays_out() {
        let (_tmp, out) = written(&spec(), 365);
        let (names, rules) = cloud_acl(&out);
        assert!(names.contains(&"station-s1.store-17".to_owned()));
        assert!(rules.iter().any(|r| r.starts_with("station-s1: ")));
        let before = snapshot(&out);
        let mut site = SiteDir::open(&out).expect("the site");
        let written = site.revoke("station-s1").expect("revoked");
        assert_eq!(written, [out.join("cloud/zenoh.json5")]);
        assert_eq!(
            changed(&before, &snapshot(&out)),
            ["cloud/zenoh.json5", "site.toml"]
        );
        let (names, rules) = cloud_acl(&out);
        assert!(
            !names.contains(&"station-s1.store-17".to_owned()),
            "{names:?}"
        );
        assert!(
            !rules.iter().any(|r| r.starts_with("station-s1: ")),
            "{rules:?}"
        );
        assert!(
            names.contains(&"station-s2.store-17".to_owned()),
            "{names:?}"
        );
        zenoh::Config::from_json5(
            &std::fs::read_to_string(out.join("cloud/zenoh.json5")).expect("readable"),
        )
        .expect("zenoh takes the new config");

        // It stays out: through a reopened site, a grown one, and any attempt to reuse it.
        let mut site = SiteDir::open(&out).expect("the site");
        assert_eq!(site.site().spec().revoked, ["station-s1"]);
        site.add_robot("panda-3", None).expect("added");
        let (names, _) = cloud_acl(&out);
        assert!(names.contains(&"robot-panda-3.store-17".to_owned()));
        assert!(
            !names.contains(&"station-s1.store-17".to_owned()),
            "{names:?}"
        );
        for err in [
            site.add_station("s1=panda-3").expect_err("revoked"),
            site.add_station("s1").expect_err("revoked"),
            site.reissue("station-s1", None).expect_err("revoked"),
            site.revoke("station-s1").expect_err("already"),
        ] {
            assert!(
                matches!(&err, Error::Revoked(m) if m == "station-s1"),
                "{err}"
            );
        }
        let err = site.revoke("cloud").expect_err("a server");
        assert!(matches!(err, Error::NotRevocable(_)), "{err}");
        let err = site.revoke("station-s9").expect_err("unknown");
        assert!(matches!(err, Error::UnknownMachine { .. }), "{err}");
    }

    #[test]
    fn a_revoked_robot_leaves_its_ros2_machines_access_control() {
        let ros2 = Spec {
            driver: RobotDriver::Ros2,
            ros2_connect: vec!["panda-2=quic/10.0.0.5:7447".into()],
            ..spec()
        };
        let (_tmp, out) = written(&ros2, 365);
        let router = out.join("ros2-panda-2/router.json5");
        let robot = "robot-panda-2.store-17";
        assert!(json(&router)["access_control"].to_string().contains(robot));
        let mut site = SiteDir::open(&out).expect("the site");
        let written = site.revoke("robot-panda-2").expect("revoked");
        assert_eq!(written, [out.join("cloud/zenoh.json5"), router.clone()]);
        let acl = json(&router)["access_control"].clone();
        assert!(!acl.to_string().contains(robot), "{acl}");
        assert_eq!(acl["policies"].as_array().map(Vec::len), Some(1), "{acl}");
        zenoh::Config::from_json5(&std::fs::read_to_string(&router).expect("readable"))
            .expect("zenoh takes it");
        let err = site.revoke("ros2-panda-2").expect_err("a server");
        assert!(matches!(err, Error::NotRevocable(_)), "{err}");
    }

    #[test]
    fn added_machines_get_a_directory_and_their_access_and_nothing_else_changes() {
        let (_tmp, out) = written(&spec(), 365);
        let mut site = SiteDir::open(&out).expect("the site");
        let before = snapshot(&out);
        site.add_robot("panda-3", None).expect("a robot");
        site.add_station("s3=panda-3").expect("a station");
        let after = snapshot(&out);
        let mut expected: Vec<String> = ["robot-panda-3", "station-s3"]
            .iter()
            .flat_map(|m| {
                [
                    "atmas.toml".to_owned(),
                    format!("atmas-{m}.service"),
                    "ca.pem".to_owned(),
                    "cert.pem".to_owned(),
                    "key.pem".to_owned(),
                    "zenoh.json5".to_owned(),
                ]
                .map(|f| format!("{m}/{f}"))
            })
            .collect();
        expected.extend(["cloud/zenoh.json5".to_owned(), "site.toml".to_owned()]);
        expected.sort();
        assert_eq!(changed(&before, &after), expected);
        for m in ["robot-panda-3", "station-s3"] {
            let dir = out.join(m);
            assert_eq!(mode(&dir.join("key.pem")), 0o600, "{m}");
            assert!(
                signed_by(&dir.join("cert.pem"), &out.join("ca/ca.pem")),
                "{m}"
            );
            assert_eq!(subject(&dir.join("cert.pem")), format!("CN={m}.store-17"));
            assert_eq!(
                std::fs::read(dir.join("ca.pem")).ok(),
                std::fs::read(out.join("ca/ca.pem")).ok()
            );
        }
        let (names, rules) = cloud_acl(&out);
        for name in ["robot-panda-3.store-17", "station-s3.store-17"] {
            assert!(names.contains(&name.to_owned()), "{names:?}");
        }
        assert!(rules.contains(&"robot-panda-3: publishes its own".to_owned()));
        let station = std::fs::read_to_string(out.join("station-s3/atmas.toml")).expect("a file");
        assert!(station.contains("robot = \"panda-3\""), "{station}");
        // The grown site is the one a fresh `certs` would make of the grown spec.
        let grown = SiteDir::open(&out).expect("the site");
        let spec = grown.site().spec();
        assert_eq!(spec.robots, ["panda-1", "panda-2", "panda-3"]);
        assert_eq!(spec.stations, ["s1=panda-1", "s2=panda-2", "s3=panda-3"]);
        for (path, text) in Site::new(spec).expect("valid").files() {
            let on_disk = std::fs::read_to_string(out.join(&path)).expect("written");
            assert_eq!(on_disk, text, "{}", path.display());
        }

        for err in [
            site.add_robot("panda-3", None).expect_err("twice"),
            site.add_station("s3=panda-1").expect_err("twice"),
        ] {
            assert!(matches!(err, Error::DuplicateMachine(_)), "{err}");
        }
        let err = site.add_station("s4=panda-9").expect_err("no such robot");
        assert!(matches!(err, Error::UnknownRobot { .. }), "{err}");
        assert!(snapshot(&out) == after, "refusals write nothing");
    }

    #[test]
    fn a_robot_added_to_a_ros2_site_gets_its_ros2_machine_too() {
        let ros2 = Spec {
            driver: RobotDriver::Ros2,
            ..spec()
        };
        let (_tmp, out) = written(&ros2, 365);
        let mut site = SiteDir::open(&out).expect("the site");
        let written = site
            .add_robot("panda-3", Some("quic/10.0.0.7:7447"))
            .expect("added");
        let pc = out.join("ros2-panda-3");
        for file in ["cert.pem", "key.pem", "router.json5"] {
            assert!(written.contains(&pc.join(file)), "{file}: {written:?}");
        }
        assert!(signed_by(&pc.join("cert.pem"), &out.join("ca/ca.pem")));
        let der = cert(&pc.join("cert.pem"));
        let c = parse(&pc.join("cert.pem"), &der).expect("a certificate");
        let sans = c
            .subject_alternative_name()
            .expect("parses")
            .expect("has names")
            .value
            .general_names
            .iter()
            .map(|n| n.to_string())
            .collect::<Vec<_>>();
        assert_eq!(
            sans,
            ["IPAddress(0a:00:00:07)"],
            "10.0.0.7, the address its robot dials"
        );
        let acl = json(&pc.join("router.json5"))["access_control"].to_string();
        assert!(acl.contains("robot-panda-3.store-17"), "{acl}");
        let toml = std::fs::read_to_string(out.join("robot-panda-3/atmas.toml")).expect("a file");
        assert!(
            toml.contains("connect = [\"quic/10.0.0.7:7447\"]"),
            "{toml}"
        );
        // The other robots' ROS 2 machines are as they were.
        assert!(
            !written
                .iter()
                .any(|p| p.starts_with(out.join("ros2-panda-1")))
        );
        let err = site
            .add_robot("panda-4", Some("tcp/10.0.0.8:7447"))
            .expect_err("in the clear");
        assert!(matches!(err, Error::Ros2Connect { .. }), "{err}");
    }

    #[test]
    fn the_ca_outlives_its_machines_tenfold() {
        let (_tmp, out) = written(&spec(), 40);
        let site = SiteDir::open(&out).expect("the site");
        assert_eq!(site.days(), 40);
        let now = time::OffsetDateTime::now_utc();
        let all = site.check_at(now).expect("checked");
        assert_eq!(all[0].machine, "ca");
        assert_eq!(all[0].subject, "CN=ATMAS site store-17 CA");
        assert_eq!(all[0].days_left, 399);
        assert_eq!(all.len(), 1 + site.machines().len());
        for c in &all[1..] {
            assert_eq!(c.days_left, 39, "{}", c.machine);
            assert_eq!(c.expiry, Expiry::Valid, "{}", c.machine);
            assert!(c.signed_by_ca, "{}", c.machine);
        }
        // A reissue is valid for the site's days, or those it is given.
        site.reissue("station-s1", Some(400)).expect("reissued");
        let all = site.check_at(now).expect("checked");
        let s1 = all
            .iter()
            .find(|c| c.machine == "station-s1")
            .expect("listed");
        assert_eq!(s1.days_left, 399);
    }

    /// Replaces `machine`'s certificate with one of the site's CA valid from `from` to
    /// `until` days from now.
    fn backdate(out: &Path, machine: &str, from: i64, until: i64) {
        let site = SiteDir::open(out).expect("the site");
        let id: Identity = site
            .site()
            .identities()
            .into_iter()
            .find(|id| id.dir == machine)
            .expect("a machine");
        let ca = Authority::load(&out.join("ca")).expect("the CA");
        let now = time::OffsetDateTime::now_utc();
        let (cert, key) = ca
            .sign(
                &id,
                now + time::Duration::days(from),
                now + time::Duration::days(until),
            )
            .expect("signed");
        replace_file(&out.join(machine).join("cert.pem"), &cert, false).expect("written");
        replace_file(&out.join(machine).join("key.pem"), &key, true).expect("written");
    }

    #[test]
    fn check_flags_expiring_certificates_and_fails_on_an_expired_one() {
        let (_tmp, out) = written(&spec(), 365);
        let site = SiteDir::open(&out).expect("the site");
        let all = site.check().expect("checked");
        assert!(all.iter().all(|c| !c.fails()), "{all:?}");
        backdate(&out, "station-s2", -10, 10);
        let all = site.check().expect("checked");
        let s2 = all
            .iter()
            .find(|c| c.machine == "station-s2")
            .expect("listed");
        assert_eq!((s2.expiry, s2.days_left), (Expiry::Expiring, 9));
        assert!(!s2.fails(), "expiring is a warning");

        backdate(&out, "robot-panda-1", -10, -1);
        let all = site.check().expect("checked");
        let failing: Vec<_> = all.iter().filter(|c| c.fails()).collect();
        assert_eq!(failing.len(), 1, "{all:?}");
        assert_eq!(failing[0].machine, "robot-panda-1");
        assert_eq!(failing[0].expiry, Expiry::Expired);
        assert!(failing[0].days_left < 0);

        // Past the machines' year, every machine but none of the CA's life.
        let later = time::OffsetDateTime::now_utc() + time::Duration::days(366);
        let all = site.check_at(later).expect("checked");
        assert_eq!(all[0].expiry, Expiry::Valid);
        assert!(
            all[1..]
                .iter()
                .all(|c| c.expiry == Expiry::Expired && c.fails())
        );

        // A revoked machine's expiry fails nothing; a certificate of another CA does.
        let mut site = SiteDir::open(&out).expect("the site");
        site.revoke("robot-panda-1").expect("revoked");
        assert!(site.check().expect("checked").iter().all(|c| !c.fails()));
        let (_other_tmp, other) = written(&spec(), 365);
        std::fs::copy(other.join("admin/cert.pem"), out.join("admin/cert.pem")).expect("copied");
        let all = site.check().expect("checked");
        let admin = all.iter().find(|c| c.machine == "admin").expect("listed");
        assert!(!admin.signed_by_ca && admin.fails(), "{admin:?}");
    }
}
