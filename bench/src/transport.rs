//! `atmas bench transport`: a robot state's round trip through the typed bus, raw Zenoh and
//! a Zenoh callback, between two peer sessions over TCP loopback, interleaved in one run.

use std::time::{Duration, Instant};

use atmas_proto::bus::{self, Publisher, Subscription};
use atmas_proto::keys::Key;
use atmas_proto::msg::RobotState;
use atmas_proto::wire;

use crate::{Error, p50_p99, robot_state};

pub(crate) async fn run(samples: usize, warmup: usize) -> Result<(), Error> {
    if samples == 0 {
        return Err(Error::Argument("--samples must be at least 1"));
    }
    let (a, b) = atmas_testkit::session_pair().await?;
    let size = wire::encode(&robot_state(1))?.len();

    // Typed path: b decodes, re-encodes and answers; a decodes the answer.
    let bus_ping = Publisher::declare(&a, Key::<RobotState>::raw("bench/bus/ping")).await?;
    let mut bus_back =
        Subscription::declare(&a, Key::<RobotState>::raw("bench/bus/pong"), 16).await?;
    let mut bus_echo_in =
        Subscription::declare(&b, Key::<RobotState>::raw("bench/bus/ping"), 16).await?;
    let bus_echo_out = Publisher::declare(&b, Key::<RobotState>::raw("bench/bus/pong")).await?;
    let bus_echo = tokio::spawn(async move {
        while let Some(d) = bus_echo_in.recv().await {
            if bus_echo_out.put(&d.msg).await.is_err() {
                break;
            }
        }
    });

    // Raw path: the same number of bytes, Zenoh's own channel handler, no decoding.
    let raw_ping = a
        .declare_publisher("bench/raw/ping")
        .await
        .map_err(Error::Zenoh)?;
    let raw_back = a
        .declare_subscriber("bench/raw/pong")
        .await
        .map_err(Error::Zenoh)?;
    let raw_echo_in = b
        .declare_subscriber("bench/raw/ping")
        .await
        .map_err(Error::Zenoh)?;
    let raw_echo_out = b
        .declare_publisher("bench/raw/pong")
        .await
        .map_err(Error::Zenoh)?;
    let raw_echo = tokio::spawn(async move {
        while let Ok(sample) = raw_echo_in.recv_async().await {
            if raw_echo_out.put(sample.payload().clone()).await.is_err() {
                break;
            }
        }
    });

    // Raw bytes delivered the way the bus delivers: a callback into a Tokio channel. Against this
    // path the bus's difference is its codec and validation alone.
    let cb_ping = a
        .declare_publisher("bench/cb/ping")
        .await
        .map_err(Error::Zenoh)?;
    let (cb_tx, mut cb_back) = tokio::sync::mpsc::channel::<zenoh::bytes::ZBytes>(16);
    let _cb_back_sub = a
        .declare_subscriber("bench/cb/pong")
        .callback(move |s| {
            let _ = cb_tx.try_send(s.payload().clone());
        })
        .await
        .map_err(Error::Zenoh)?;
    let cb_echo_out = b
        .declare_publisher("bench/cb/pong")
        .await
        .map_err(Error::Zenoh)?;
    let (echo_tx, mut echo_rx) = tokio::sync::mpsc::channel::<zenoh::bytes::ZBytes>(16);
    let _cb_echo_sub = b
        .declare_subscriber("bench/cb/ping")
        .callback(move |s| {
            let _ = echo_tx.try_send(s.payload().clone());
        })
        .await
        .map_err(Error::Zenoh)?;
    let cb_echo = tokio::spawn(async move {
        while let Some(p) = echo_rx.recv().await {
            if cb_echo_out.put(p).await.is_err() {
                break;
            }
        }
    });

    let wait = Duration::from_secs(5);
    if !bus_ping.wait_matched(wait).await? {
        return Err(Error::NeverMatched("the bus echo"));
    }
    let raw_listener = raw_ping.matching_listener().await.map_err(Error::Zenoh)?;
    if !raw_ping
        .matching_status()
        .await
        .map_err(Error::Zenoh)?
        .matching()
    {
        tokio::time::timeout(wait, raw_listener.recv_async())
            .await
            .map_err(|_| Error::NeverMatched("the raw echo"))?
            .map_err(Error::Zenoh)?;
    }
    // The reverse direction matches later than the forward one; a first round trip proves both.
    let mut probe = robot_state(0);
    loop {
        bus_ping.put(&probe).await?;
        if tokio::time::timeout(Duration::from_millis(200), bus_back.recv())
            .await
            .is_ok()
        {
            break;
        }
        probe.seq += 1;
    }
    let raw_payload = vec![0x5a_u8; size];
    loop {
        raw_ping
            .put(raw_payload.clone())
            .await
            .map_err(Error::Zenoh)?;
        if tokio::time::timeout(Duration::from_millis(200), raw_back.recv_async())
            .await
            .is_ok()
        {
            break;
        }
    }

    loop {
        cb_ping
            .put(raw_payload.clone())
            .await
            .map_err(Error::Zenoh)?;
        if tokio::time::timeout(Duration::from_millis(200), cb_back.recv())
            .await
            .is_ok()
        {
            break;
        }
    }

    let mut bus_us = Vec::with_capacity(samples);
    let mut cb_us = Vec::with_capacity(samples);
    let mut raw_us = Vec::with_capacity(samples);
    let block = 500;
    let total = warmup + samples;
    let mut seq = 1;
    // Interleaved blocks, so that drift in the machine's load falls on both paths alike.
    for start in (0..total).step_by(block) {
        for i in start..(start + block).min(total) {
            seq += 1;
            let t = Instant::now();
            bus_ping.put(&robot_state(seq)).await?;
            bus_back
                .recv()
                .await
                .ok_or(Error::Stopped("the bus echo"))?;
            if i >= warmup {
                bus_us.push(t.elapsed().as_secs_f64() * 1e6);
            }
        }
        for i in start..(start + block).min(total) {
            let t = Instant::now();
            raw_ping
                .put(raw_payload.clone())
                .await
                .map_err(Error::Zenoh)?;
            raw_back.recv_async().await.map_err(Error::Zenoh)?;
            if i >= warmup {
                raw_us.push(t.elapsed().as_secs_f64() * 1e6);
            }
        }
        for i in start..(start + block).min(total) {
            let t = Instant::now();
            cb_ping
                .put(raw_payload.clone())
                .await
                .map_err(Error::Zenoh)?;
            cb_back
                .recv()
                .await
                .ok_or(Error::Stopped("the callback echo"))?;
            if i >= warmup {
                cb_us.push(t.elapsed().as_secs_f64() * 1e6);
            }
        }
    }
    bus_echo.abort();
    raw_echo.abort();
    cb_echo.abort();
    let (typed, raw, cb) = (p50_p99(bus_us), p50_p99(raw_us), p50_p99(cb_us));
    println!(
        "transport round trip, {size}-byte robot state, {samples} samples per path, \
         TCP loopback, two peer sessions, paths interleaved in blocks of {block}"
    );
    let row = |name: &str, [p50, p99]: &[f64; 2]| {
        println!("  {name:<38} p50 {p50:8.1} µs   p99 {p99:8.1} µs");
    };
    row("raw zenoh, default FIFO handler", &raw);
    row("raw zenoh, callback -> tokio channel", &cb);
    row("typed bus (codec + validation)", &typed);
    for (name, base) in [("default handler", &raw), ("callback", &cb)] {
        println!(
            "  bus / raw {name:<28} p50 {:6.3}   p99 {:6.3}   (bus adds {:+.1} % at p50)",
            typed[0] / base[0],
            typed[1] / base[1],
            (typed[0] / base[0] - 1.0) * 100.0
        );
    }
    bus::close(&a, crate::CLOSE_TIMEOUT).await;
    bus::close(&b, crate::CLOSE_TIMEOUT).await;
    Ok(())
}
