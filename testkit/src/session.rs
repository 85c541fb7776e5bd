//! Zenoh peers on loopback.

use atmas_proto::bus::{self, ZenohSettings};
use zenoh::Session;

use crate::Error;

/// Two peers on loopback: `a` listens, `b` connects to it.
pub async fn session_pair() -> Result<(Session, Session), Error> {
    let port = crate::free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let a = bus::open(&ZenohSettings {
        listen: vec![endpoint.clone()],
        ..ZenohSettings::default()
    })
    .await
    .map_err(Error::Session)?;
    let b = bus::open(&ZenohSettings {
        connect: vec![endpoint],
        ..ZenohSettings::default()
    })
    .await
    .map_err(Error::Session)?;
    Ok((a, b))
}
