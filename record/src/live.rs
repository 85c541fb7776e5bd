//! The live view: the translated channels served over Foxglove's WebSocket protocol.

use std::collections::HashMap;
use std::sync::Arc;

use crate::translate::Out;
use crate::{Error, Result};

/// The Foxglove live view.
pub(crate) struct Live {
    context: Arc<foxglove::Context>,
    pub(crate) server: foxglove::WebSocketServerHandle,
    channels: HashMap<String, Arc<foxglove::RawChannel>>,
    pub(crate) port: u16,
}

impl Live {
    pub(crate) async fn start(port: u16) -> Result<Self> {
        let context = foxglove::Context::new();
        let server = context
            .websocket_server()
            .name("atmas")
            .bind("127.0.0.1", port)
            .start()
            .await
            .map_err(|source| Error::Live { port, source })?;
        let port = server.port();
        Ok(Self {
            context,
            server,
            channels: HashMap::new(),
            port,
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
