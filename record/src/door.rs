//! The live view's door: a loopback listener in front of the Foxglove server that lets a web
//! page in only from an allowed origin.
//!
//! Loopback keeps other machines out, but not the web pages of the machine's own browser: a
//! WebSocket is not bound by the same-origin policy, so any page could open the live view and
//! read the cameras. Browsers say which page opens a socket (`Origin`); the door reads the
//! upgrade request's head, refuses an origin not on its list with `403`, and passes everything
//! else, head included, to the server untouched. A request without an `Origin` is not a
//! browser's, and a local process could reach the server anyway.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;

/// The origin of Foxglove's own web app, let in by default.
pub const FOXGLOVE_APP: &str = "https://app.foxglove.dev";
/// Longest request head read before the door decides; a WebSocket upgrade's is a few hundred
/// bytes.
const MAX_HEAD: usize = 8 * 1024;
/// How long a client has to send its request head.
const HEAD_TIMEOUT: Duration = Duration::from_secs(5);
/// Connections open at once, at most: the live view has a handful of viewers.
const MAX_CONNECTIONS: usize = 32;

/// Listens on `listener` until `stop`, passing allowed connections to `server`.
pub(crate) fn open(
    listener: TcpListener,
    server: SocketAddr,
    origins: Arc<[String]>,
    stop: CancellationToken,
) {
    let permits = Arc::new(Semaphore::new(MAX_CONNECTIONS));
    tokio::spawn(async move {
        loop {
            let (client, _) = tokio::select! {
                () = stop.cancelled() => return,
                accepted = listener.accept() => match accepted {
                    Ok(c) => c,
                    Err(e) => {
                        tracing::warn!("live view: accept failed: {e}");
                        tokio::time::sleep(Duration::from_millis(100)).await;
                        continue;
                    }
                },
            };
            // Over the bound, the newest connection waits for none: it is closed.
            let Ok(permit) = Arc::clone(&permits).try_acquire_owned() else {
                continue;
            };
            let (origins, stop) = (Arc::clone(&origins), stop.clone());
            tokio::spawn(async move {
                tokio::select! {
                    () = stop.cancelled() => {}
                    () = pass(client, server, &origins) => {}
                }
                drop(permit);
            });
        }
    });
}

/// One connection: its head read and judged, then piped to the server or refused.
async fn pass(mut client: TcpStream, server: SocketAddr, origins: &[String]) {
    let head = match tokio::time::timeout(HEAD_TIMEOUT, read_head(&mut client)).await {
        Ok(Some(head)) => head,
        Ok(None) | Err(_) => return,
    };
    if let Some(origin) = origin(&head)
        && !origins.iter().any(|o| o.eq_ignore_ascii_case(origin))
    {
        tracing::warn!("live view: refused a page from {origin:?}");
        let _ = client
            .write_all(b"HTTP/1.1 403 Forbidden\r\ncontent-length: 0\r\nconnection: close\r\n\r\n")
            .await;
        return;
    }
    let Ok(mut upstream) = TcpStream::connect(server).await else {
        return;
    };
    if upstream.write_all(&head).await.is_ok() {
        let _ = tokio::io::copy_bidirectional(&mut client, &mut upstream).await;
    }
}

/// The bytes up to and including the blank line ending the request head (and whatever came
/// with them), or `None` if the client closes or sends more than [`MAX_HEAD`] first.
async fn read_head(client: &mut TcpStream) -> Option<Vec<u8>> {
    let mut head = Vec::with_capacity(1024);
    let mut chunk = [0u8; 1024];
    loop {
        let n = client.read(&mut chunk).await.ok()?;
        if n == 0 {
            return None;
        }
        head.extend_from_slice(&chunk[..n]);
        if head.windows(4).any(|w| w == b"\r\n\r\n") {
            return Some(head);
        }
        if head.len() > MAX_HEAD {
            return None;
        }
    }
}

/// The `Origin` header's value in a request head, if it has one.
fn origin(head: &[u8]) -> Option<&str> {
    let end = head.windows(4).position(|w| w == b"\r\n\r\n")?;
    let text = std::str::from_utf8(&head[..end]).ok()?;
    text.split("\r\n").skip(1).find_map(|line| {
        let (name, value) = line.split_once(':')?;
        name.trim()
            .eq_ignore_ascii_case("origin")
            .then(|| value.trim())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_origin_is_read_from_the_head_alone() {
        let head = b"GET / HTTP/1.1\r\nHost: x\r\norigin:  https://evil.example \r\n\r\nOrigin: no";
        assert_eq!(origin(head), Some("https://evil.example"));
        assert_eq!(origin(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n"), None);
        // The request line is not a header, however it reads.
        assert_eq!(origin(b"Origin: x\r\nHost: y\r\n\r\n"), None);
        assert_eq!(
            origin(b"GET / HTTP/1.1\r\nOrigin: x"),
            None,
            "an unfinished head"
        );
    }
}
