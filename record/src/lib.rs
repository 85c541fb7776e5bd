//! Recording a site's bus to MCAP, serving it live to Foxglove, and playing it back.
//!
//! Every sample under `atmas/<site>/**` is written twice over: once as it came (one channel per
//! key, the wire bytes untouched, so a replay can put them back on the bus bit-exactly), and once
//! translated into Foxglove's well-known schemas (images, transforms, a 3D scene, JSON for the
//! goal probabilities and trial results) that Foxglove and other MCAP viewers show without a
//! plug-in. The live view serves the translated channels over Foxglove's WebSocket protocol.
//!
//! ```no_run
//! # async fn example(session: &zenoh::Session) -> Result<(), atmas_record::Error> {
//! use atmas_record::{RecordOptions, Recorder, playback};
//!
//! let options = RecordOptions {
//!     out: Some("site.mcap".into()),
//!     ..RecordOptions::default()
//! };
//! let recorder = Recorder::start(session, "lab", &options).await?;
//! // … the site runs …
//! let stats = recorder.finish().await?;
//! println!("{}", stats.to_json());
//!
//! let mut samples = playback::read("site.mcap".as_ref())?;
//! playback::leave_out_commands(&mut samples);
//! playback::play(session, &samples, 1.0).await?;
//! # Ok(())
//! # }
//! ```

mod door;
mod error;
mod file;
mod live;
pub mod monitor;
pub mod playback;
mod recorder;
mod translate;

pub use door::FOXGLOVE_APP;
pub use error::Error;

/// What this crate's fallible functions return.
pub type Result<T, E = Error> = std::result::Result<T, E>;
pub use recorder::{RAW_ENCODING, RecordOptions, RecordStats, Recorder};
