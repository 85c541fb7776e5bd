//! The MCAP file: one channel per key for the wire bytes as they came, one per Foxglove topic.
//!
//! Written with the `mcap` crate rather than the Foxglove SDK's MCAP sink because the sink sets
//! every message's publish time to its log time, and the raw channels keep each message's own
//! stamp there.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use atmas_proto::msg::kind_name;
use atmas_proto::wire::WIRE_VERSION;

use crate::recorder::{RAW_ENCODING, Raw};
use crate::translate::Out;
use crate::{Error, Result};

/// The MCAP file being written.
pub(crate) struct McapFile {
    writer: mcap::Writer<BufWriter<File>>,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, u16>,
    sequence: HashMap<u16, u32>,
}

impl McapFile {
    pub(crate) fn create(path: &Path) -> Result<Self> {
        use std::os::unix::fs::OpenOptionsExt;
        // The camera's frames and the trials' results: its owner's alone.
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .mode(0o600)
            .open(path)
            .map_err(|source| Error::Create {
                path: path.to_owned(),
                source,
            })?;
        // JPEG frames are most of the bytes and do not compress: chunks stay uncompressed.
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .create(BufWriter::new(file))?;
        Ok(Self {
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: HashMap::new(),
        })
    }

    fn schema(&mut self, name: &str, encoding: &str, data: &[u8]) -> Result<u16> {
        if let Some(&id) = self.schemas.get(name) {
            return Ok(id);
        }
        let id = self.writer.add_schema(name, encoding, data)?;
        self.schemas.insert(name.to_owned(), id);
        Ok(id)
    }

    fn channel(
        &mut self,
        topic: &str,
        schema: u16,
        encoding: &str,
        metadata: &[(&str, String)],
    ) -> Result<u16> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let metadata = metadata
            .iter()
            .map(|(k, v)| ((*k).to_owned(), v.clone()))
            .collect();
        let id = self
            .writer
            .add_channel(schema, topic, encoding, &metadata)?;
        self.channels.insert(topic.to_owned(), id);
        Ok(id)
    }

    fn message(&mut self, channel: u16, log_ns: u64, publish_ns: u64, data: &[u8]) -> Result<()> {
        let sequence = self.sequence.entry(channel).or_insert(0);
        *sequence = sequence.wrapping_add(1);
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: *sequence,
                log_time: log_ns,
                publish_time: publish_ns,
            },
            data,
        )?;
        Ok(())
    }

    pub(crate) fn raw(&mut self, raw: &Raw, publish_ns: u64) -> Result<()> {
        let channel = match self.channels.get(&raw.key) {
            Some(&id) => id,
            None => {
                // A key carries one message type: the first sample names the channel's schema.
                let name = match raw.bytes[..] {
                    [v, k, ..] => kind_name(k).map_or_else(
                        || format!("atmas.wire.v{v}.kind{k}"),
                        |n| format!("atmas.wire.v{v}.{n}"),
                    ),
                    _ => "atmas.wire.unknown".to_owned(),
                };
                let text = format!(
                    "ATMAS wire format (atmas_proto::wire): [version, kind, postcard body]; \
                     this build writes version {WIRE_VERSION}. Schema {name}."
                );
                let schema = self.schema(&name, RAW_ENCODING, text.as_bytes())?;
                self.channel(
                    &raw.key,
                    schema,
                    RAW_ENCODING,
                    &[("wire_version", WIRE_VERSION.to_string())],
                )?
            }
        };
        self.message(channel, raw.log_ns, publish_ns, &raw.bytes)
    }

    pub(crate) fn foxglove(&mut self, out: &Out, log_ns: u64) -> Result<()> {
        let channel = match self.channels.get(&out.topic) {
            Some(&id) => id,
            None => {
                let schema =
                    self.schema(&out.schema.name, &out.schema.encoding, &out.schema.data)?;
                self.channel(&out.topic, schema, &out.encoding, &[])?
            }
        };
        self.message(channel, log_ns, out.publish_ns, &out.data)
    }

    pub(crate) fn finish(mut self) -> Result<()> {
        self.writer.finish()?;
        let mut file = self.writer.into_inner();
        file.flush().map_err(Error::Flush)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use atmas_proto::msg::{Heartbeat, Origin};
    use atmas_proto::wire;
    use foxglove::Encode;
    use foxglove::messages as fg;

    use super::*;
    use crate::playback;

    #[test]
    fn raw_channels_keep_the_wire_bytes_and_foxglove_channels_their_schema() {
        let dir = atmas_testkit::temp_dir().expect("a temp dir");
        let path = dir.path().join("t.mcap");
        let state = atmas_testkit::robot_state("panda-1").seq(3).build();
        let beat = Heartbeat {
            robot: "panda-1".into(),
            origin: Origin::new("s1"),
            seq: 1,
            stamp_ns: 7,
        };
        let raws = [
            Raw {
                key: "atmas/lab/robot/panda-1/state".into(),
                bytes: wire::encode(&state).expect("encodes"),
                log_ns: 20,
            },
            Raw {
                key: "atmas/lab/robot/panda-1/heartbeat/s1".into(),
                bytes: wire::encode(&beat).expect("encodes"),
                log_ns: 10,
            },
            // Not a message of any kind this build knows: kept, under a schema that says so.
            Raw {
                key: "atmas/lab/robot/panda-1/state".into(),
                bytes: vec![WIRE_VERSION, 250, 1, 2],
                log_ns: 30,
            },
        ];
        let tf = fg::FrameTransform::default();
        let mut data = Vec::new();
        tf.encode(&mut data).expect("encodes");
        let out = Out {
            topic: "/tf".into(),
            schema: fg::FrameTransform::get_schema().expect("a schema"),
            encoding: fg::FrameTransform::get_message_encoding(),
            data,
            publish_ns: 5,
        };
        let mut file = McapFile::create(&path).expect("created");
        for (i, raw) in raws.iter().enumerate() {
            file.raw(raw, 100 + i as u64).expect("written");
        }
        file.foxglove(&out, 40).expect("written");
        file.finish().expect("finished");
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&path)
                .expect("there")
                .permissions()
                .mode();
            assert_eq!(mode & 0o777, 0o600, "a recording is its owner's alone");
        }

        // Playback reads the raw channels alone, in log-time order, bytes as they came.
        let samples = playback::read(&path).expect("readable");
        let got: Vec<(u64, &str, &[u8])> = samples
            .iter()
            .map(|s| (s.log_ns, s.key.as_str(), &s.bytes[..]))
            .collect();
        let want: Vec<(u64, &str, &[u8])> = [&raws[1], &raws[0], &raws[2]]
            .iter()
            .map(|r| (r.log_ns, r.key.as_str(), &r.bytes[..]))
            .collect();
        assert_eq!(got, want);

        let bytes = std::fs::read(&path).expect("read back");
        let messages: Vec<_> = mcap::MessageStream::new(&bytes)
            .expect("MCAP")
            .map(|m| m.expect("a whole record"))
            .collect();
        let channel = |topic: &str| {
            let m = messages
                .iter()
                .find(|m| m.channel.topic == topic)
                .unwrap_or_else(|| panic!("a channel {topic}"));
            let schema = m.channel.schema.as_ref().expect("a schema");
            (
                schema.name.clone(),
                m.channel.message_encoding.clone(),
                m.publish_time,
            )
        };
        let v = WIRE_VERSION;
        assert_eq!(
            channel("atmas/lab/robot/panda-1/state"),
            (
                format!("atmas.wire.v{v}.RobotState"),
                RAW_ENCODING.into(),
                100
            ),
            "the first sample names the channel; publish time is the message's own"
        );
        assert_eq!(
            channel("atmas/lab/robot/panda-1/heartbeat/s1"),
            (
                format!("atmas.wire.v{v}.Heartbeat"),
                RAW_ENCODING.into(),
                101
            )
        );
        assert_eq!(
            channel("/tf"),
            ("foxglove.FrameTransform".into(), "protobuf".into(), 5)
        );
        let tf_log = messages
            .iter()
            .find(|m| m.channel.topic == "/tf")
            .map(|m| m.log_time);
        assert_eq!(tf_log, Some(40));
        let wire_versions: Vec<_> = messages
            .iter()
            .filter(|m| m.channel.message_encoding == RAW_ENCODING)
            .map(|m| m.channel.metadata.get("wire_version").cloned())
            .collect();
        assert!(wire_versions.iter().all(|w| *w == Some(v.to_string())));
    }
}
