//! `dexloop bench ui`: the console's frame time with every panel and the live cameras, on a
//! session running teleop and recording on the real clock, and the control loop's jitter with the
//! console drawing against the same session without it.
//!
//! A frame here is what the console costs the UI thread: building every panel from the snapshot,
//! uploading new camera frames as texture deltas, and tessellating the shapes into meshes. The
//! rasterization of those meshes by the GPU driver is not included.

use super::app::ConsoleApp;
use super::assets::assets_dir;
use crate::clock::secs_to_ns;
use crate::session::jitter::{JitterObserver, JitterReport, jitter_report, quantile};
use crate::session::live::{LiveOptions, LiveSession, OperatorAction};
use serde::Serialize;
use std::time::{Duration, Instant};

/// The console's target frame period (60 Hz display).
const FRAME_PERIOD: Duration = Duration::from_micros(16_667);
/// Screen size of the benchmarked console (points).
const SCREEN: [f32; 2] = [1600.0, 1000.0];
/// Time the loop runs before measuring, so cameras and thumbnails are all live.
const WARM_UP_S: f64 = 1.0;

/// Frame times (ms) and loop jitter with and without the console.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct UiBenchReport {
    pub frames: usize,
    pub cameras: usize,
    pub frame_ms_median: f64,
    pub frame_ms_p99: f64,
    pub frame_ms_max: f64,
    pub jitter_with_gui: JitterReport,
    pub jitter_headless: JitterReport,
}

/// Run the same teleop + recording session twice for `seconds` each, once with the console drawing
/// at 60 Hz and once without. `make_options` builds the session options of each run.
pub(crate) fn bench_ui(seconds: f64, mut make_options: impl FnMut() -> LiveOptions) -> anyhow::Result<UiBenchReport> {
    let (with_gui, frame_ms, cameras) = run(seconds, make_options(), true)?;
    let (headless, _, _) = run(seconds, make_options(), false)?;
    let mut sorted = frame_ms.clone();
    sorted.sort_by(f64::total_cmp);
    Ok(UiBenchReport {
        frames: sorted.len(),
        cameras,
        frame_ms_median: quantile(&sorted, 0.5),
        frame_ms_p99: quantile(&sorted, 0.99),
        frame_ms_max: sorted.last().copied().unwrap_or(0.0),
        jitter_with_gui: with_gui,
        jitter_headless: headless,
    })
}

fn run(seconds: f64, mut options: LiveOptions, draw: bool) -> anyhow::Result<(JitterReport, Vec<f64>, usize)> {
    let (observer, starts) = JitterObserver::new(4096);
    options.observers.push(Box::new(observer));
    let period_ns = options.session.control.period_ns();
    let mut session = LiveSession::open(options)?;
    let start_ns = session.start_ns();
    let first_tick_by = Instant::now() + Duration::from_secs(5);
    while session.snapshot().is_none() {
        anyhow::ensure!(Instant::now() < first_tick_by, "the control loop did not tick within 5 s");
        std::thread::sleep(Duration::from_millis(5));
    }
    session.act(&OperatorAction::EngageTeleop)?;
    std::thread::sleep(Duration::from_secs_f64(WARM_UP_S));
    session.act(&OperatorAction::ToggleEpisode)?;
    let cameras = session.snapshot().map(|s| s.cameras.len()).unwrap_or(0);
    let mut frame_ms = Vec::new();
    if draw {
        let mut console = ConsoleApp::new(session, &assets_dir())?;
        let ctx = egui::Context::default();
        let begin = Instant::now();
        let end = begin + Duration::from_secs_f64(seconds);
        let mut next = begin;
        while Instant::now() < end {
            let input = egui::RawInput {
                screen_rect: Some(egui::Rect::from_min_size(egui::Pos2::ZERO, egui::Vec2::from(SCREEN))),
                time: Some(begin.elapsed().as_secs_f64()),
                ..Default::default()
            };
            let t0 = Instant::now();
            let mut output = ctx.run_ui(input, |ui| console.console_ui(ui));
            let meshes = ctx.tessellate(std::mem::take(&mut output.shapes), output.pixels_per_point);
            std::hint::black_box((meshes.len(), output.textures_delta.set.len()));
            // No GPU here: the texture uploads are built (that is part of the frame) and dropped.
            output.textures_delta.clear();
            frame_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            next += FRAME_PERIOD;
            if let Some(wait) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        session = console.into_session();
    } else {
        std::thread::sleep(Duration::from_secs_f64(seconds));
    }
    session.act(&OperatorAction::ToggleEpisode)?;
    session.shutdown()?;
    let starts = starts.lock().map_err(|_| anyhow::anyhow!("jitter log poisoned"))?.clone();
    // Only the measured stretch: from the end of the warm-up on.
    let from = start_ns + secs_to_ns(WARM_UP_S);
    let skip = starts.iter().take_while(|t| **t < from).count();
    let report = jitter_report(&starts[skip..], start_ns + skip as u64 * period_ns, period_ns);
    Ok((report, frame_ms, cameras))
}
