//! `atmas play`: a recording's raw messages come back on their keys byte for byte.

use std::time::Duration;

use atmas_proto::bus::{self, Subscription, ZenohSettings};
use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::RobotState;
use atmas_proto::wire;

use crate::harness::*;

fn state(seq: u64) -> RobotState {
    RobotState {
        stamp_ns: seq * 1_000_000,
        joints: vec![0.1 * seq as f64],
        ..idle_state("panda-1", seq)
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn play_puts_the_raw_messages_back_in_order() {
    let site = unique_site("play");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let key = keys.robot("panda-1", Topic::State);
    let sent: Vec<Vec<u8>> = (1..=3)
        .map(|i| wire::encode(&state(i)).expect("encodes"))
        .collect();
    let recording = dir.path().join("run.mcap");
    {
        let file = std::fs::File::create(&recording).expect("create");
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .create(std::io::BufWriter::new(file))
            .expect("a writer");
        let schema = writer
            .add_schema("atmas.wire.v3.RobotState", "", &[])
            .expect("schema");
        let channel = writer
            .add_channel(schema, &key, "atmas-postcard", &Default::default())
            .expect("channel");
        // A Foxglove-side channel with another encoding is not played.
        let other = writer
            .add_channel(0, "/panda-1/intent", "json", &Default::default())
            .expect("channel");
        for (i, bytes) in sent.iter().enumerate() {
            let header = |channel_id| mcap::records::MessageHeader {
                channel_id,
                sequence: i as u32,
                log_time: 1_000_000_000 + i as u64 * 10_000_000,
                publish_time: 0,
            };
            writer
                .write_to_known_channel(&header(channel), bytes)
                .expect("write");
            writer
                .write_to_known_channel(&header(other), b"{}")
                .expect("write");
        }
        writer.finish().expect("finish");
    }
    let port = free_port();
    let listener = bus::open(&ZenohSettings {
        config_file: None,
        listen: vec![endpoint(port)],
        connect: vec![],
    })
    .await
    .expect("session");
    let mut states = Subscription::<RobotState>::declare(&listener, key, 16)
        .await
        .expect("subscribe");
    let config = dir.path().join("play.toml");
    std::fs::write(
        &config,
        format!("[zenoh]\nconnect = [{:?}]\n", endpoint(port)),
    )
    .expect("config");
    let args = [
        "play".to_owned(),
        recording.display().to_string(),
        "--config".into(),
        config.display().to_string(),
        "--speed".into(),
        "5".into(),
    ];
    let printed = tokio::task::spawn_blocking(move || {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        ok(&args)
    })
    .await
    .expect("play ran");
    assert!(printed.contains("played 3 messages on 1 keys"), "{printed}");
    for i in 1..=3 {
        let got = tokio::time::timeout(Duration::from_secs(5), states.recv())
            .await
            .expect("a replayed state")
            .expect("open");
        assert_eq!(got.msg, state(i), "in order, as recorded");
        assert_eq!(
            wire::encode(&got.msg).expect("encodes"),
            sent[i as usize - 1]
        );
    }
    bus::close(&listener, Duration::from_secs(1)).await;
}
