//! Who may reach the console, and who may drive from it.
//!
//! Browsers let any page open a WebSocket to `127.0.0.1`, and a name the attacker controls can
//! be made to resolve to it (DNS rebinding), so the console answers only requests whose `Host`
//! is one of its own names, opens sockets only for pages of its own origin (or configured
//! ones), and serves nothing, not the page, its status or a socket, to a client that
//! presents no token. Opening the printed address (`/?token=…`) starts a session: an
//! `HttpOnly`, `SameSite=Strict` cookie, and a redirect to an address without the token, so
//! that it is in no later URL, history or proxy log. The station's token drives; the watch
//! token only watches. A client that is not a browser may present either token as
//! `Authorization: Bearer …` instead.

use std::collections::VecDeque;
use std::net::IpAddr;
use std::path::Path;
use std::sync::Mutex;

use axum::http::{HeaderMap, header};

use subtle::ConstantTimeEq;

use crate::Error;
use crate::config::ConsoleConfig;

/// Shortest token a token file may hold: 32 characters of 64 possible each is 192 bits.
const TOKEN_MIN_CHARS: usize = 32;
/// Longest token accepted, from a file or a page: anything longer is not one of ours.
const TOKEN_MAX_CHARS: usize = 256;

/// Why a text is not a [`ConsoleToken`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum BadToken {
    /// Too short to be hard to guess, or too long to be one of ours.
    #[error("a token is {TOKEN_MIN_CHARS} to {TOKEN_MAX_CHARS} characters, this one {chars}")]
    Length {
        /// How many characters the text has.
        chars: usize,
    },
    /// A character an address does not carry as it is: the token rides in the console's URL.
    #[error("{0:?} is not one of A–Z, a–z, 0–9, '-', '_', '.', '~'")]
    Character(char),
}

/// The station's console secret: a page that presents it may drive, one that does not may
/// only watch. Its `Debug` does not show it, so logging a config does not leak it.
#[derive(Clone)]
pub struct ConsoleToken(String);

impl std::fmt::Debug for ConsoleToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ConsoleToken(..)")
    }
}

impl PartialEq for ConsoleToken {
    fn eq(&self, other: &Self) -> bool {
        self.matches(&other.0)
    }
}

impl ConsoleToken {
    /// A new random token: 32 bytes from the operating system's generator, as hex.
    pub fn generate() -> Result<Self, Error> {
        use rand::TryRngCore;
        let mut bytes = [0u8; 32];
        rand::rngs::OsRng
            .try_fill_bytes(&mut bytes)
            .map_err(|e| Error::Token {
                path: None,
                reason: format!("the system's random source failed: {e}"),
            })?;
        Ok(Self(hex(&bytes)))
    }

    /// The token in `path` (surrounding whitespace ignored): refused if others than its
    /// owner may read the file.
    pub fn read(path: &Path) -> Result<Self, Error> {
        use std::os::unix::fs::PermissionsExt;
        let bad = |reason: String| Error::Token {
            path: Some(path.to_owned()),
            reason,
        };
        let mode = std::fs::metadata(path)
            .map_err(|e| bad(e.to_string()))?
            .permissions()
            .mode();
        if mode & 0o077 != 0 {
            return Err(bad(format!(
                "others may read or write it (mode {:o}): chmod 600 it",
                mode & 0o777
            )));
        }
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        Self::new(text.trim()).map_err(|e| bad(e.to_string()))
    }

    /// `text` as a token, if it is long enough and of characters an address carries as they
    /// are.
    pub fn new(text: &str) -> Result<Self, BadToken> {
        let chars = text.chars().count();
        if !(TOKEN_MIN_CHARS..=TOKEN_MAX_CHARS).contains(&chars) {
            return Err(BadToken::Length { chars });
        }
        if let Some(c) = text.chars().find(|c| !url_safe(*c)) {
            return Err(BadToken::Character(c));
        }
        Ok(Self(text.to_owned()))
    }

    /// The token, for the console's address.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// Whether `given` is this token, in time that does not depend on where they differ.
    pub fn matches(&self, given: &str) -> bool {
        bool::from(self.0.as_bytes().ct_eq(given.as_bytes()))
    }
}

fn url_safe(c: char) -> bool {
    c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '~')
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// A `Host` header (or an allowed host) split into its lowercased name and port; `None` when
/// it is not one. An IPv6 address keeps its brackets.
pub(crate) fn split_host(host: &str) -> Option<(String, Option<u16>)> {
    let host = host.trim().to_ascii_lowercase();
    if host.is_empty() || host.len() > 255 {
        return None;
    }
    let (name, port) = if let Some(rest) = host.strip_prefix('[') {
        let (inside, after) = rest.split_once(']')?;
        inside.parse::<std::net::Ipv6Addr>().ok()?;
        let port = match after {
            "" => None,
            p => Some(p.strip_prefix(':')?.parse().ok()?),
        };
        (format!("[{inside}]"), port)
    } else {
        match host.split_once(':') {
            Some((name, port)) => (name.to_owned(), Some(port.parse().ok()?)),
            None => (host.clone(), None),
        }
    };
    let name_ok = name.starts_with('[')
        || (!name.is_empty()
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '.' | '_')));
    name_ok.then_some((name, port))
}

/// Why an `allowed_origins` entry is not an origin.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub(crate) enum BadOrigin {
    #[error("an origin is scheme://host[:port]")]
    NoScheme,
    #[error("{0:?} is not http or https")]
    Scheme(String),
    #[error("an origin has no path, and its host is a name or address")]
    Host,
}

/// Why an `allowed_origins` entry is not an origin, if it is not.
pub(crate) fn check_origin_entry(origin: &str) -> Result<(), BadOrigin> {
    let Some((scheme, authority)) = origin.split_once("://") else {
        return Err(BadOrigin::NoScheme);
    };
    if !matches!(scheme, "http" | "https") {
        return Err(BadOrigin::Scheme(scheme.to_owned()));
    }
    if split_host(authority).is_none() {
        return Err(BadOrigin::Host);
    }
    Ok(())
}

/// What a page may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Role {
    /// The station's token: drive, switch autonomy, stop.
    Drive,
    /// The watch token: the view and the status, nothing that moves the arm.
    Watch,
}

/// The cookie that carries a page's session.
pub(crate) const SESSION_COOKIE: &str = "atmas_console";

/// Sessions kept; opening the address once more starts another, and the oldest is forgotten.
const SESSIONS: usize = 64;

/// The console's access rules, built from its config and the address it is bound to.
#[derive(Debug)]
pub(crate) struct Access {
    port: u16,
    listen: IpAddr,
    hosts: Vec<(String, Option<u16>)>,
    origins: Vec<String>,
    token: ConsoleToken,
    watch: ConsoleToken,
    /// Sessions started by a token, newest last, each a random id and what it may do.
    sessions: Mutex<VecDeque<(ConsoleToken, Role)>>,
}

impl Access {
    pub(crate) fn new(
        config: &ConsoleConfig,
        bound: std::net::SocketAddr,
        token: ConsoleToken,
        watch: ConsoleToken,
    ) -> Self {
        Self {
            port: bound.port(),
            listen: bound.ip(),
            hosts: config
                .allowed_hosts
                .iter()
                .filter_map(|h| split_host(h))
                .collect(),
            origins: config
                .allowed_origins
                .iter()
                .map(|o| o.trim_end_matches('/').to_ascii_lowercase())
                .collect(),
            token,
            watch,
            sessions: Mutex::new(VecDeque::with_capacity(SESSIONS)),
        }
    }

    /// Whether the console answers a request with this `Host` header: its listen address,
    /// loopback by name or address at its port, any address at its port when it listens on
    /// all of them (an address is not a name an attacker's DNS can rebind), or a configured
    /// name.
    pub(crate) fn host_allowed(&self, host: &str) -> bool {
        let Some((name, port)) = split_host(host) else {
            return false;
        };
        if self
            .hosts
            .iter()
            .any(|(n, p)| *n == name && (p.is_none() || *p == port))
        {
            return true;
        }
        if port != Some(self.port) {
            return false;
        }
        let ip = name
            .trim_start_matches('[')
            .trim_end_matches(']')
            .parse::<IpAddr>()
            .ok();
        name == "localhost"
            || ip.is_some_and(|ip| {
                ip.is_loopback() || ip == self.listen || self.listen.is_unspecified()
            })
    }

    /// Whether a page of `origin` may open the socket, asked with `Host: host` (already
    /// allowed): the console's own origin, whose host is the one the request was sent to, or
    /// a configured one. The scheme is not compared: only the console serves at its address,
    /// over HTTP, or over HTTPS itself or through a proxy.
    pub(crate) fn origin_allowed(&self, origin: &str, host: &str) -> bool {
        let origin = origin.trim().to_ascii_lowercase();
        if self.origins.contains(&origin) {
            return true;
        }
        let Some((scheme, authority)) = origin.split_once("://") else {
            return false;
        };
        matches!(scheme, "http" | "https")
            && split_host(authority).is_some()
            && split_host(authority) == split_host(host)
    }

    /// What `given` lets a page do, if it is one of the console's tokens.
    pub(crate) fn token_role(&self, given: &str) -> Option<Role> {
        if self.token.matches(given) {
            Some(Role::Drive)
        } else if self.watch.matches(given) {
            Some(Role::Watch)
        } else {
            None
        }
    }

    /// Starts a session that may do what `role` allows; its id, for the cookie.
    pub(crate) fn open_session(&self, role: Role) -> Result<ConsoleToken, Error> {
        let id = ConsoleToken::generate()?;
        let mut sessions = self
            .sessions
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if sessions.len() == SESSIONS {
            sessions.pop_front();
        }
        sessions.push_back((id.clone(), role));
        Ok(id)
    }

    /// What a request with `headers` may do: its session cookie's role, or its bearer
    /// token's; `None` for a client that presents neither.
    pub(crate) fn role(&self, headers: &HeaderMap) -> Option<Role> {
        if let Some(id) = cookie(headers, SESSION_COOKIE) {
            let sessions = self
                .sessions
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            // Every entry is compared, in constant time each.
            let found = sessions.iter().fold(
                None,
                |found, (s, role)| if s.matches(id) { Some(*role) } else { found },
            );
            if found.is_some() {
                return found;
            }
        }
        let bearer = headers
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))?;
        self.token_role(bearer.trim())
    }
}

/// The value of cookie `name` in `headers`, if it has one.
fn cookie<'h>(headers: &'h HeaderMap, name: &str) -> Option<&'h str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .find_map(|pair| {
            let (k, v) = pair.trim().split_once('=')?;
            (k == name).then_some(v)
        })
}

/// The `token` parameter of a query string, if there is one.
pub(crate) fn token_param(query: Option<&str>) -> Option<&str> {
    query?
        .split('&')
        .find_map(|pair| pair.strip_prefix("token="))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn access(listen: &str, hosts: &[&str], origins: &[&str]) -> Access {
        let config = ConsoleConfig {
            allowed_hosts: hosts.iter().map(|h| (*h).to_owned()).collect(),
            allowed_origins: origins.iter().map(|o| (*o).to_owned()).collect(),
            ..ConsoleConfig::default()
        };
        let token = ConsoleToken::new(&"a".repeat(40)).expect("a token");
        let watch = ConsoleToken::new(&"w".repeat(40)).expect("a token");
        Access::new(&config, listen.parse().expect("an address"), token, watch)
    }

    #[test]
    fn only_the_consoles_own_names_are_answered() {
        let a = access(
            "127.0.0.1:8080",
            &["station-1.local", "console.lab:9000"],
            &[],
        );
        for ok in [
            "127.0.0.1:8080",
            "localhost:8080",
            "LOCALHOST:8080",
            "[::1]:8080",
            "station-1.local",
            "station-1.local:8443",
            "console.lab:9000",
        ] {
            assert!(a.host_allowed(ok), "{ok}");
        }
        for refused in [
            "evil.example",
            "evil.example:8080",
            "localhost:8081",
            "localhost",
            "127.0.0.1",
            "192.168.1.5:8080",
            "console.lab:9001",
            "console.lab",
            "127.0.0.1:8080:1",
            "",
            "[::1",
            "local host:8080",
        ] {
            assert!(!a.host_allowed(refused), "{refused}");
        }
        // Listening on every address, every address is the console's, names still are not.
        let all = access("0.0.0.0:8080", &[], &[]);
        assert!(all.host_allowed("192.168.1.5:8080"));
        assert!(all.host_allowed("[fe80::1]:8080"));
        assert!(!all.host_allowed("evil.example:8080"));
        assert!(!all.host_allowed("192.168.1.5:80"));
    }

    #[test]
    fn only_the_consoles_own_origin_and_configured_ones_open_the_socket() {
        let a = access("127.0.0.1:8080", &[], &["https://headset.lab:8443"]);
        assert!(a.origin_allowed("http://127.0.0.1:8080", "127.0.0.1:8080"));
        assert!(a.origin_allowed("https://LOCALHOST:8080", "localhost:8080"));
        assert!(a.origin_allowed("https://headset.lab:8443", "127.0.0.1:8080"));
        assert!(!a.origin_allowed("http://evil.example", "127.0.0.1:8080"));
        assert!(!a.origin_allowed("http://127.0.0.1:9999", "127.0.0.1:8080"));
        assert!(!a.origin_allowed("http://localhost:8080", "127.0.0.1:8080"));
        assert!(!a.origin_allowed("null", "127.0.0.1:8080"));
        assert!(!a.origin_allowed("file://", "127.0.0.1:8080"));
        assert!(!a.origin_allowed("ftp://127.0.0.1:8080", "127.0.0.1:8080"));
    }

    #[test]
    fn an_origin_entry_is_a_scheme_and_a_host() {
        assert_eq!(check_origin_entry("https://headset.lab:8443"), Ok(()));
        assert_eq!(check_origin_entry("http://[::1]:8080"), Ok(()));
        assert_eq!(check_origin_entry("headset.lab"), Err(BadOrigin::NoScheme));
        assert_eq!(
            check_origin_entry("ftp://headset.lab"),
            Err(BadOrigin::Scheme("ftp".into()))
        );
        assert_eq!(
            check_origin_entry("https://headset.lab/page"),
            Err(BadOrigin::Host)
        );
    }

    #[test]
    fn tokens_are_long_random_and_compared_whole() {
        let t = ConsoleToken::generate().expect("a token");
        let u = ConsoleToken::generate().expect("a token");
        assert_eq!(t.as_str().len(), 64);
        assert_ne!(t, u);
        assert!(t.matches(t.as_str()));
        assert!(!t.matches(&t.as_str()[..63]));
        assert!(!t.matches(""));
        assert!(!format!("{t:?}").contains(t.as_str()));
        assert_eq!(
            ConsoleToken::new("short"),
            Err(BadToken::Length { chars: 5 })
        );
        assert_eq!(
            ConsoleToken::new(&"a".repeat(TOKEN_MAX_CHARS + 1)),
            Err(BadToken::Length {
                chars: TOKEN_MAX_CHARS + 1
            })
        );
        assert_eq!(
            ConsoleToken::new(&"é".repeat(40)),
            Err(BadToken::Character('é'))
        );
        assert_eq!(
            ConsoleToken::new(&"a/".repeat(20)),
            Err(BadToken::Character('/'))
        );
        assert_eq!(token_param(Some("x=1&token=abc")), Some("abc"));
        assert_eq!(token_param(Some("tokens=abc")), None);
        assert_eq!(token_param(None), None);
    }

    #[test]
    fn a_token_file_is_read_and_checked() {
        let dir = std::env::temp_dir().join(format!("atmas-token-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a directory");
        let good = dir.join("good");
        std::fs::write(&good, format!("{}\n", "k".repeat(48))).expect("write");
        {
            use std::os::unix::fs::PermissionsExt;
            let shared = dir.join("shared");
            std::fs::write(&shared, "k".repeat(48)).expect("write");
            std::fs::set_permissions(&shared, std::fs::Permissions::from_mode(0o644))
                .expect("chmod");
            let refused = ConsoleToken::read(&shared).expect_err("readable by others");
            assert!(refused.to_string().contains("chmod 600"), "{refused}");
            std::fs::set_permissions(&good, std::fs::Permissions::from_mode(0o600)).expect("chmod");
        }
        assert_eq!(
            ConsoleToken::read(&good).expect("read").as_str(),
            "k".repeat(48)
        );
        let bad = dir.join("bad");
        std::fs::write(&bad, "hunter2").expect("write");
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&bad, std::fs::Permissions::from_mode(0o600)).expect("chmod");
        }
        // The file's error names the file and carries the token's refusal as its reason.
        match ConsoleToken::read(&bad) {
            Err(Error::Token {
                path: Some(path),
                reason,
            }) => {
                assert_eq!(path, bad);
                assert_eq!(reason, BadToken::Length { chars: 7 }.to_string());
            }
            other => panic!("expected a token error, got {other:?}"),
        }
        assert!(ConsoleToken::read(&dir.join("missing")).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_token_starts_a_session_its_cookie_carries_and_nothing_else_does() {
        let a = access("127.0.0.1:8080", &[], &[]);
        assert_eq!(a.token_role(&"a".repeat(40)), Some(Role::Drive));
        assert_eq!(a.token_role(&"w".repeat(40)), Some(Role::Watch));
        assert_eq!(a.token_role("nope"), None);
        let headers = |pairs: &[(header::HeaderName, String)]| {
            let mut h = HeaderMap::new();
            for (k, v) in pairs {
                h.append(k, v.parse().expect("a header value"));
            }
            h
        };
        assert_eq!(a.role(&HeaderMap::new()), None);
        let id = a.open_session(Role::Watch).expect("a session");
        let with = |id: &str| headers(&[(header::COOKIE, format!("x=1; {SESSION_COOKIE}={id}"))]);
        assert_eq!(a.role(&with(id.as_str())), Some(Role::Watch));
        assert_eq!(a.role(&with(&"0".repeat(64))), None, "a made-up session");
        let bearer = headers(&[(header::AUTHORIZATION, format!("Bearer {}", "a".repeat(40)))]);
        assert_eq!(a.role(&bearer), Some(Role::Drive));
        // The oldest session goes once as many newer ones have started.
        for _ in 0..SESSIONS {
            a.open_session(Role::Drive).expect("a session");
        }
        assert_eq!(a.role(&with(id.as_str())), None);
    }
}
