//! The live view: the translated channels served over Foxglove's WebSocket protocol, on
//! loopback, behind the [door](crate::door) that keeps other origins' web pages out.

use std::collections::HashMap;
use std::sync::Arc;

use tokio_util::sync::{CancellationToken, DropGuard};

use crate::translate::Out;
use crate::{Error, Result, door};

/// The Foxglove live view.
pub(crate) struct Live {
    context: Arc<foxglove::Context>,
    pub(crate) server: foxglove::WebSocketServerHandle,
    channels: HashMap<String, Arc<foxglove::RawChannel>>,
    /// The door's port: the one viewers connect to.
    pub(crate) port: u16,
    _door: DropGuard,
}

impl Live {
    /// Serves on loopback `port` (0: any free one), letting web pages in from `origins` only.
    pub(crate) async fn start(port: u16, origins: &[String]) -> Result<Self> {
        let listener = tokio::net::TcpListener::bind(("127.0.0.1", port))
            .await
            .map_err(|source| Error::Listen { port, source })?;
        let port = listener
            .local_addr()
            .map_err(|source| Error::Listen { port, source })?
            .port();
        let context = foxglove::Context::new();
        // The server itself on a port of its own, which only the door is told.
        let server = context
            .websocket_server()
            .name("atmas")
            .bind("127.0.0.1", 0)
            .start()
            .await
            .map_err(|source| Error::Live { port, source })?;
        let stop = CancellationToken::new();
        door::open(
            listener,
            ([127, 0, 0, 1], server.port()).into(),
            origins.into(),
            stop.clone(),
        );
        Ok(Self {
            context,
            server,
            channels: HashMap::new(),
            port,
            _door: stop.drop_guard(),
        })
    }

    pub(crate) fn log(&mut self, out: &Out, log_ns: u64) -> Result<()> {
        let channel = match self.channels.get(&out.topic) {
            Some(c) => c,
            None => {
                let c = self
                    .context
                    .channel_builder(out.topic.clone())
                    .message_encoding(out.encoding.clone())
                    .schema(out.schema.clone())
                    .build_raw()
                    .map_err(|source| Error::Channel {
                        topic: out.topic.clone(),
                        source,
                    })?;
                self.channels.entry(out.topic.clone()).or_insert(c)
            }
        };
        channel.log_with_meta(&out.data, foxglove::PartialMetadata::with_log_time(log_ns));
        Ok(())
    }
}
