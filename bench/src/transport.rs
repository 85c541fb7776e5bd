//! `atmas bench transport`: a robot state's round trip through the typed bus, raw Zenoh and
//! a Zenoh callback, between two peer sessions over TCP loopback, interleaved in one run.

use std::time::{Duration, Instant};

use atmas_proto::bus::{self, Publisher, Subscription};
use atmas_proto::keys::Key;
use atmas_proto::msg::RobotState;
use atmas_proto::wire;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use zenoh::Session;
use zenoh::bytes::ZBytes;
use zenoh::handlers::FifoChannelHandler;
use zenoh::sample::Sample;

use crate::{Error, p50_p99, robot_state};

/// Round trips per path before the next path takes its turn.
const BLOCK: usize = 500;

/// One way of sending a robot state's bytes from session a to session b and back: a's ends
/// of it (b's echo runs as its own task).
enum Path {
    /// The typed bus: b decodes, re-encodes and answers; a decodes the answer.
    Bus {
        ping: Publisher<RobotState>,
        back: Subscription<RobotState>,
    },
    /// The same number of bytes, Zenoh's own channel handler, no decoding.
    Raw {
        ping: zenoh::pubsub::Publisher<'static>,
        back: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
        payload: Vec<u8>,
    },
    /// Raw bytes delivered the way the bus delivers: a callback into a Tokio channel. Against
    /// this path the bus's difference is its codec and validation alone.
    Callback {
        ping: zenoh::pubsub::Publisher<'static>,
        back: mpsc::Receiver<ZBytes>,
        _back_sub: zenoh::pubsub::Subscriber<()>,
        payload: Vec<u8>,
    },
}

impl Path {
    async fn bus(a: &Session, b: &Session) -> Result<(Self, JoinHandle<()>), Error> {
        let ping = Publisher::declare(a, Key::<RobotState>::raw("bench/bus/ping")).await?;
        let back = Subscription::declare(a, Key::<RobotState>::raw("bench/bus/pong"), 16).await?;
        let mut echo_in =
            Subscription::declare(b, Key::<RobotState>::raw("bench/bus/ping"), 16).await?;
        let echo_out = Publisher::declare(b, Key::<RobotState>::raw("bench/bus/pong")).await?;
        let echo = tokio::spawn(async move {
            while let Some(d) = echo_in.recv().await {
                if echo_out.put(&d.msg).await.is_err() {
                    break;
                }
            }
        });
        Ok((Self::Bus { ping, back }, echo))
    }

    async fn raw(a: &Session, b: &Session, size: usize) -> Result<(Self, JoinHandle<()>), Error> {
        let ping = a.declare_publisher("bench/raw/ping").await?;
        let back = a.declare_subscriber("bench/raw/pong").await?;
        let echo_in = b.declare_subscriber("bench/raw/ping").await?;
        let echo_out = b.declare_publisher("bench/raw/pong").await?;
        let echo = tokio::spawn(async move {
            while let Ok(sample) = echo_in.recv_async().await {
                if echo_out.put(sample.payload().clone()).await.is_err() {
                    break;
                }
            }
        });
        let payload = vec![0x5a_u8; size];
        Ok((
            Self::Raw {
                ping,
                back,
                payload,
            },
            echo,
        ))
    }

    async fn callback(
        a: &Session,
        b: &Session,
        size: usize,
    ) -> Result<(Self, JoinHandle<()>), Error> {
        let ping = a.declare_publisher("bench/cb/ping").await?;
        let (back_tx, back) = mpsc::channel::<ZBytes>(16);
        let _back_sub = a
            .declare_subscriber("bench/cb/pong")
            .callback(move |s| {
                let _ = back_tx.try_send(s.payload().clone());
            })
            .await?;
        let echo_out = b.declare_publisher("bench/cb/pong").await?;
        let (echo_tx, mut echo_rx) = mpsc::channel::<ZBytes>(16);
        let echo_sub = b
            .declare_subscriber("bench/cb/ping")
            .callback(move |s| {
                let _ = echo_tx.try_send(s.payload().clone());
            })
            .await?;
        let echo = tokio::spawn(async move {
            let _echo_sub = echo_sub;
            while let Some(p) = echo_rx.recv().await {
                if echo_out.put(p).await.is_err() {
                    break;
                }
            }
        });
        let payload = vec![0x5a_u8; size];
        let path = Self::Callback {
            ping,
            back,
            _back_sub,
            payload,
        };
        Ok((path, echo))
    }

    /// Waits until b's end of the forward direction is matched; the callback path has no
    /// listener of its own and leaves it to [`Path::first_round_trip`].
    async fn wait_matched(&self, wait: Duration) -> Result<(), Error> {
        match self {
            Self::Bus { ping, .. } => {
                if !ping.wait_matched(wait).await? {
                    return Err(Error::NeverMatched("the bus echo"));
                }
            }
            Self::Raw { ping, .. } => {
                let listener = ping.matching_listener().await?;
                if !ping.matching_status().await?.matching() {
                    tokio::time::timeout(wait, listener.recv_async())
                        .await
                        .map_err(|_| Error::NeverMatched("the raw echo"))??;
                }
            }
            Self::Callback { .. } => {}
        }
        Ok(())
    }

    /// The reverse direction matches later than the forward one; a first round trip proves
    /// both.
    async fn first_round_trip(&mut self) -> Result<(), Error> {
        let mut seq = 0;
        loop {
            let answer = self.round_trip(seq);
            if let Ok(answered) = tokio::time::timeout(Duration::from_millis(200), answer).await {
                return answered;
            }
            seq += 1;
        }
    }

    async fn round_trip(&mut self, seq: u64) -> Result<(), Error> {
        match self {
            Self::Bus { ping, back } => {
                ping.put(&robot_state(seq)).await?;
                back.recv().await.ok_or(Error::Stopped("the bus echo"))?;
            }
            Self::Raw {
                ping,
                back,
                payload,
            } => {
                ping.put(payload.clone()).await?;
                back.recv_async().await?;
            }
            Self::Callback {
                ping,
                back,
                payload,
                ..
            } => {
                ping.put(payload.clone()).await?;
                back.recv()
                    .await
                    .ok_or(Error::Stopped("the callback echo"))?;
            }
        }
        Ok(())
    }
}

pub(crate) async fn run(samples: usize, warmup: usize) -> Result<(), Error> {
    if samples == 0 {
        return Err(Error::Argument("--samples must be at least 1"));
    }
    let (a, b) = atmas_testkit::session_pair().await?;
    let size = wire::encode(&robot_state(1))?.len();
    // Measured in this order within each block: bus, raw, callback.
    let declared = [
        Path::bus(&a, &b).await?,
        Path::raw(&a, &b, size).await?,
        Path::callback(&a, &b, size).await?,
    ];
    let (mut paths, echoes): (Vec<Path>, Vec<JoinHandle<()>>) = declared.into_iter().unzip();
    for path in &mut paths {
        path.wait_matched(Duration::from_secs(5)).await?;
    }
    for path in &mut paths {
        path.first_round_trip().await?;
    }
    let times = measure(&mut paths, samples, warmup).await?;
    for echo in echoes {
        echo.abort();
    }
    let [typed, raw, cb] = times.map(p50_p99);
    println!(
        "transport round trip, {size}-byte robot state, {samples} samples per path, \
         TCP loopback, two peer sessions, paths interleaved in blocks of {BLOCK}"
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

/// Each path's round-trip times in µs, the warm-up left out. Interleaved blocks, so that drift
/// in the machine's load falls on every path alike.
async fn measure(
    paths: &mut [Path],
    samples: usize,
    warmup: usize,
) -> Result<[Vec<f64>; 3], Error> {
    let mut times: [Vec<f64>; 3] = std::array::from_fn(|_| Vec::with_capacity(samples));
    let total = warmup + samples;
    let mut seq = 1;
    for start in (0..total).step_by(BLOCK) {
        for (path, times) in paths.iter_mut().zip(&mut times) {
            for i in start..(start + BLOCK).min(total) {
                seq += 1;
                let t = Instant::now();
                path.round_trip(seq).await?;
                if i >= warmup {
                    times.push(t.elapsed().as_secs_f64() * 1e6);
                }
            }
        }
    }
    Ok(times)
}
