//! `atmas snapshot`: the operator's composited view now, as a PNG (the paper's Fig. 3).
//!
//! It joins the site as its own session, takes the robot's scene, a stereo pair, its state and
//! the latest prediction, plan and edge path, draws the markers as the operator node does (the
//! edge's path while the robot picks on its own, the cloud's plan otherwise), and writes both
//! eyes side by side (or one).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use atmas_operator::markers::{self, Image, MarkerStyle, PathOverlay, PathShown};
use atmas_proto::bus::{self, Subscription};
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::{
    CameraFrame, EdgePath, Eye, IntentUpdate, NodeKind, Plan, RobotState, Scene, SceneRequest,
};
use atmas_proto::time::now_ns;

use crate::config::ConfigFile;

/// Which eyes go into the picture.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum Eyes {
    Left,
    Right,
    Both,
}

#[derive(Debug, clap::Args)]
pub(crate) struct SnapshotArgs {
    /// The PNG to write.
    #[arg(long)]
    out: PathBuf,
    /// TOML config file: its `[operator]` site and robot and its `[zenoh]` table.
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Which eyes.
    #[arg(long, value_enum, default_value = "both")]
    eyes: Eyes,
    /// Without markers (the FTW view).
    #[arg(long)]
    plain: bool,
    /// Seconds to wait for the frames, the prediction and the plan.
    #[arg(long, default_value_t = 10.0)]
    wait: f64,
}

pub(crate) async fn run(args: SnapshotArgs) -> anyhow::Result<()> {
    let file = ConfigFile::load(args.config.as_deref())?;
    let robot = file.operator.robot.clone();
    let keys = Keys::new(&file.operator.site)?;
    let session = bus::open(&file.zenoh(NodeKind::Operator))
        .await
        .context("opening the zenoh session")?;
    let result = capture(&session, &keys, &robot, &args).await;
    bus::close(&session, crate::CLOSE_TIMEOUT).await;
    let (image, markers_drawn) = result?;
    write_png(&args.out, &image)?;
    println!(
        "{}: {}×{} px, {}",
        args.out.display(),
        image.width,
        image.height,
        if markers_drawn {
            "with markers"
        } else {
            "no markers (no path yet, or --plain)"
        }
    );
    Ok(())
}

async fn capture(
    session: &zenoh::Session,
    keys: &Keys,
    robot: &str,
    args: &SnapshotArgs,
) -> anyhow::Result<(Image, bool)> {
    let wait = Duration::from_secs_f64(args.wait.max(0.1));
    let deadline = Instant::now() + wait;
    let mut left = Subscription::declare(session, keys.port(robot, port::CAMERA_LEFT), 4).await?;
    let mut right = Subscription::declare(session, keys.port(robot, port::CAMERA_RIGHT), 4).await?;
    let mut intents = Subscription::declare(session, keys.port(robot, port::INTENT), 64).await?;
    let mut plans = Subscription::declare(session, keys.port(robot, port::PLAN), 64).await?;
    let mut states = Subscription::declare(session, keys.port(robot, port::STATE), 64).await?;
    let mut paths = Subscription::declare(session, keys.port(robot, port::PATH), 64).await?;
    let scene: Scene = bus::query(session, &keys.scene_service(robot), &SceneRequest {}, wait)
        .await
        .with_context(|| format!("asking {robot}'s edge for its scene"))?;
    let (mut l, mut r): (Option<CameraFrame>, Option<CameraFrame>) = (None, None);
    let (mut intent, mut plan): (Option<IntentUpdate>, Option<Plan>) = (None, None);
    let (mut state, mut path): (Option<RobotState>, Option<EdgePath>) = (None, None);
    // Frames of one pair share a sequence number; take the first complete pair once there is
    // a path to show, or the last pair when the time is up.
    loop {
        let pair = matches!((&l, &r), (Some(a), Some(b)) if a.seq == b.seq);
        let shown = PathOverlay::choose(
            &scene,
            state.as_ref(),
            path.as_ref(),
            plan.as_ref(),
            intent.as_ref(),
            now_ns(),
        )
        .1;
        // The cloud's plan is coloured by its prediction; during a pick the cloud publishes
        // one only when it changes, so the robot's path is not kept waiting for it.
        let ready = match shown {
            Some(PathShown::Robot) => true,
            Some(PathShown::Cloud) => intent.is_some(),
            None => false,
        };
        if pair && (ready || args.plain) {
            break;
        }
        let left_over = deadline.saturating_duration_since(Instant::now());
        if left_over.is_zero() {
            anyhow::ensure!(pair, "no stereo pair from {robot} within {wait:?}");
            break;
        }
        tokio::select! {
            Some(d) = left.recv() => l = Some(d.msg),
            Some(d) = right.recv() => r = Some(d.msg),
            Some(d) = intents.recv() => intent = Some(d.msg),
            Some(d) = plans.recv() => plan = Some(d.msg),
            Some(d) = states.recv() => state = Some(d.msg),
            Some(d) = paths.recv() => path = Some(d.msg),
            () = tokio::time::sleep(left_over) => {}
        }
    }
    let style = MarkerStyle::default();
    let (overlay, shown) = PathOverlay::choose(
        &scene,
        state.as_ref(),
        path.as_ref(),
        plan.as_ref(),
        intent.as_ref(),
        now_ns(),
    );
    // The FTW view: neither markers nor a frame.
    let (overlay, drawn) = if args.plain {
        let bare = PathOverlay {
            segments: &[],
            framed: None,
            ..overlay
        };
        (bare, false)
    } else {
        (overlay, shown.is_some())
    };
    let mut eyes = Vec::new();
    for (eye, frame) in [(Eye::Left, &l), (Eye::Right, &r)] {
        let wanted = match args.eyes {
            Eyes::Both => true,
            Eyes::Left => eye == Eye::Left,
            Eyes::Right => eye == Eye::Right,
        };
        if let (true, Some(frame)) = (wanted, frame) {
            let mut image = Image::decode(frame)?;
            markers::draw_path(&mut image, &overlay, eye, &style);
            eyes.push(image);
        }
    }
    Ok((side_by_side(&eyes), drawn))
}

/// The images next to each other, left to right, on the height of the tallest.
fn side_by_side(images: &[Image]) -> Image {
    let width: u32 = images.iter().map(|i| i.width).sum();
    let height = images.iter().map(|i| i.height).max().unwrap_or(0);
    let mut out = Image::filled(width, height, [0, 0, 0]);
    let mut x0 = 0usize;
    for image in images {
        let (w, h) = (image.width as usize, image.height as usize);
        for y in 0..h {
            let src = &image.rgb[y * w * 3..(y + 1) * w * 3];
            let at = (y * width as usize + x0) * 3;
            out.rgb[at..at + w * 3].copy_from_slice(src);
        }
        x0 += w;
    }
    out
}

fn write_png(path: &std::path::Path, image: &Image) -> anyhow::Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), image.width, image.height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(&image.rgb)?;
    writer.finish()?;
    Ok(())
}
