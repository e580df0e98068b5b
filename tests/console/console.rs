//! The operator console against the simulated rig: egui_kittest drives the real panels by label
//! and by key over a live session on the virtual clock, and every test checks the session state
//! and the recorded episode, not only the widgets. The last test renders the main screen in its
//! key states with wgpu (Mesa lavapipe in CI) and compares them with the committed snapshots.

use dexloop::control::{AlarmSource, Mode};
use dexloop::devices::DeviceHealth;
use dexloop::layout::Side;
use dexloop::record::{EpisodeKind, FileState, Outcome, SessionIndex, read_frames};
use dexloop::session::control_loop::{LoopCommand, SimAction};
use dexloop::session::live::{LiveOptions, LiveSession, LiveSnapshot};
use dexloop::session::rl_view::{RlPhase, RlView};
use dexloop::session::station::ClockKind;
use dexloop::ui::ConsoleApp;
use dexloop::ui::timeline::TIMELINE_LABEL;
use egui::Key;
use egui_kittest::kittest::Queryable;
use egui_kittest::{Harness, SnapshotOptions};
use std::path::{Path, PathBuf};
use std::sync::Arc;

const SESSION: &str = "console-test";

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn options(
    dir: &Path,
    clock: ClockKind,
    observers: Vec<Box<dyn dexloop::session::observer::TickObserver>>,
) -> LiveOptions {
    LiveOptions {
        rig: root().join("devices/sim.toml"),
        session: Default::default(),
        clock,
        seed: 7,
        recordings: dir.to_path_buf(),
        session_name: SESSION.into(),
        episode: Default::default(),
        calibration_out: Some(dir.join("calibration.toml")),
        observers,
        rl: None,
    }
}

fn console(dir: &Path) -> ConsoleApp {
    let live = LiveSession::open(options(dir, ClockKind::Virtual, Vec::new())).unwrap();
    ConsoleApp::new(live, &root().join("ui-assets")).unwrap()
}

fn harness(app: ConsoleApp) -> Harness<'static, ConsoleApp> {
    Harness::builder()
        .with_size(egui::vec2(1600.0, 1000.0))
        .build_ui_state(|ui, app: &mut ConsoleApp| app.console_ui(ui), app)
}

/// Run the loop for `seconds` of simulated time, then draw.
fn advance(h: &mut Harness<ConsoleApp>, seconds: f64) {
    h.state_mut().session_mut().advance_s(seconds);
    h.run_steps(2);
}

fn press(h: &mut Harness<ConsoleApp>, key: Key) {
    h.key_press(key);
    h.run_steps(1);
}

fn click(h: &mut Harness<ConsoleApp>, label: &str) {
    h.get_by_label(label).click();
    h.run_steps(1);
}

fn snap(h: &Harness<ConsoleApp>) -> Arc<LiveSnapshot> {
    h.state().session().snapshot().unwrap()
}

fn session_dir(dir: &Path) -> PathBuf {
    dir.join(SESSION)
}

/// Policy, rollback, alignment and takeover up to a running blend.
fn policy_rollback_and_takeover(h: &mut Harness<ConsoleApp>) {
    click(h, "Run policy");
    advance(h, 0.5);
    assert_eq!(snap(h).mode, Mode::Policy);
    press(h, Key::Enter);
    advance(h, 3.5);
    let s = snap(h);
    assert_eq!(s.open_episode.as_ref().map(|e| e.kind), Some(EpisodeKind::Policy));
    assert!(s.policy_chunks > 0, "the scripted policy ran no chunk");

    // Scrub with the keys: the point starts 1 s back and moves 0.1 s per press.
    for _ in 0..5 {
        press(h, Key::ArrowLeft);
    }
    let span = snap(h).rollback_span_s;
    assert!((h.state().rollback_offset_s() - 1.5).abs() < 1e-9, "{} (span {span})", h.state().rollback_offset_s());
    press(h, Key::ArrowRight);
    assert!((h.state().rollback_offset_s() - 1.4).abs() < 1e-9);
    // And with the mouse: the middle of the 5 s strip is 2.5 s back.
    click(h, TIMELINE_LABEL);
    assert!((h.state().rollback_offset_s() - 2.5).abs() < 0.05, "{}", h.state().rollback_offset_s());
    for _ in 0..5 {
        press(h, Key::ArrowRight);
    }
    let offset = h.state().rollback_offset_s();
    assert!((offset - 2.0).abs() < 0.05);

    let before_ns = snap(h).now_ns;
    press(h, Key::R);
    advance(h, 0.1);
    let s = snap(h);
    assert_eq!(s.mode, Mode::Rollback);
    let point = s.rollback_point_ns.unwrap();
    let back_s = (before_ns - point) as f64 / 1e9;
    assert!((back_s - offset).abs() < 0.07, "rolled back {back_s} s for a {offset} s point");
    advance(h, 3.0);
    assert_eq!(snap(h).mode, Mode::Hold, "the rollback should have reached its point and held");

    click(h, "Sim: align hands");
    advance(h, 3.0);
    let s = snap(h);
    let alignment = s.frame.as_ref().unwrap().alignment;
    assert!(alignment.aligned, "operator not aligned: max error {}", alignment.max_error_rad);
    assert!(h.query_by_label_contains("ALIGNED  max").is_some());

    press(h, Key::Space);
    advance(h, 1.0);
    let s = snap(h);
    assert_eq!(s.mode, Mode::Blend);
    let alpha = s.frame.as_ref().unwrap().blend_alpha.unwrap();
    assert!((0.3..0.7).contains(&alpha), "alpha {alpha} one second into a 2 s blend");
}

#[test]
fn dagger_correction_by_keys_and_clicks_is_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = harness(console(dir.path()));
    assert!(h.query_by_label("not recording").is_some());
    policy_rollback_and_takeover(&mut h);
    advance(&mut h, 1.5);
    let s = snap(&h);
    assert_eq!(s.mode, Mode::Teleop, "after the blend the operator drives");
    assert_eq!(s.last_takeover.map(|t| t.0), Some(true));

    press(&mut h, Key::S);
    advance(&mut h, 0.2);
    let s = snap(&h);
    assert!(s.open_episode.is_none());
    assert_eq!(s.episodes.len(), 1);
    assert_eq!((s.episodes[0].kind, s.episodes[0].outcome), (Some(EpisodeKind::Correction), Outcome::Success));
    assert!(h.query_by_label("correction").is_some() && h.query_by_label("success").is_some());

    let index = SessionIndex::load(&session_dir(dir.path())).unwrap().unwrap();
    let entry = &index.episodes[0];
    assert_eq!(
        (entry.kind, entry.outcome, entry.state),
        (EpisodeKind::Correction, Outcome::Success, FileState::Complete)
    );
    let frames = read_frames(&session_dir(dir.path()).join(&entry.file)).unwrap();
    let modes: Vec<Mode> = frames.iter().map(|f| f.mode).collect();
    for mode in [Mode::Policy, Mode::Rollback, Mode::Hold, Mode::Blend, Mode::Teleop] {
        assert!(modes.contains(&mode), "no {mode:?} frame recorded");
    }
    let alphas: Vec<f64> = frames.iter().filter_map(|f| f.blend_alpha).collect();
    assert!(alphas.windows(2).all(|w| w[1] >= w[0]), "blend alpha must rise");
    assert!(alphas.first().is_some_and(|a| *a < 0.1) && alphas.last().is_some_and(|a| *a > 0.9), "{alphas:?}");
    assert!(frames.iter().filter(|f| f.mode == Mode::Blend).all(|f| f.intervention));
}

#[test]
fn discard_and_rerecord_ask_first_and_labels_reach_the_index() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = harness(console(dir.path()));
    click(&mut h, "Teleop");
    press(&mut h, Key::Enter);
    advance(&mut h, 1.0);
    let s = snap(&h);
    assert_eq!(s.mode, Mode::Teleop);
    assert_eq!(s.open_episode.as_ref().map(|e| (e.index, e.kind)), Some((0, EpisodeKind::Demonstration)));
    assert!(s.recording.file.is_some());

    // Backspace asks; N keeps the episode.
    press(&mut h, Key::Backspace);
    assert!(h.state().pending_confirmation().is_some());
    assert!(h.query_by_label("Yes, delete it (Y)").is_some());
    advance(&mut h, 0.2);
    assert!(snap(&h).open_episode.is_some(), "nothing is discarded before the operator confirms");
    press(&mut h, Key::N);
    advance(&mut h, 0.2);
    assert!(h.state().pending_confirmation().is_none());
    assert!(snap(&h).open_episode.is_some());

    // Backspace again, confirmed with the button: the file goes.
    press(&mut h, Key::Backspace);
    click(&mut h, "Yes, delete it (Y)");
    advance(&mut h, 0.2);
    let s = snap(&h);
    assert!(s.open_episode.is_none());
    assert_eq!(s.episodes[0].outcome, Outcome::Discarded);
    assert!(!session_dir(dir.path()).join("0000.mcap").exists());
    assert!(!session_dir(dir.path()).join("0000.mcap.partial").exists());

    // Re-record asks too; Y confirms: episode 1 is dropped and episode 2 starts with its settings.
    press(&mut h, Key::Enter);
    advance(&mut h, 1.0);
    click(&mut h, "Re-record");
    assert!(h.state().pending_confirmation().is_some());
    press(&mut h, Key::Y);
    advance(&mut h, 1.0);
    let s = snap(&h);
    assert_eq!(s.open_episode.as_ref().map(|e| e.index), Some(2));
    assert_eq!(s.episodes.last().map(|e| (e.index, e.outcome)), Some((1, Outcome::Discarded)));

    // Enter keeps it unlabelled; F then labels the closed episode.
    press(&mut h, Key::Enter);
    advance(&mut h, 0.2);
    press(&mut h, Key::F);
    advance(&mut h, 0.2);
    let s = snap(&h);
    assert_eq!(s.episodes.last().map(|e| (e.index, e.outcome)), Some((2, Outcome::Failure)));
    let index = SessionIndex::load(&session_dir(dir.path())).unwrap().unwrap();
    let got: Vec<(u32, Outcome)> = index.episodes.iter().map(|e| (e.index, e.outcome)).collect();
    assert_eq!(got, vec![(0, Outcome::Discarded), (1, Outcome::Discarded), (2, Outcome::Failure)]);
    assert!(read_frames(&session_dir(dir.path()).join("0002.mcap")).unwrap().len() >= 25);
}

#[test]
fn escape_holds_then_stops_and_device_faults_show() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = harness(console(dir.path()));
    advance(&mut h, 1.5);
    let s = snap(&h);
    assert!(s.devices.iter().all(|d| d.state == DeviceHealth::Ok), "{:?}", s.devices);
    let camera = s.devices.iter().find(|d| d.name == "camera head").unwrap();
    assert!((camera.rate_hz - 30.0).abs() < 2.0, "camera rate {}", camera.rate_hz);

    click(&mut h, "Teleop");
    advance(&mut h, 0.5);
    assert_eq!(snap(&h).mode, Mode::Teleop);
    press(&mut h, Key::Escape);
    advance(&mut h, 0.1);
    assert_eq!(snap(&h).mode, Mode::Hold);
    press(&mut h, Key::Escape);
    advance(&mut h, 0.1);
    assert_eq!(snap(&h).mode, Mode::EStop);
    click(&mut h, "Release e-stop");
    advance(&mut h, 0.1);
    assert_eq!(snap(&h).mode, Mode::Hold);

    let dropout = SimAction::GloveDropout { side: Side::Right, duration_s: 2.0 };
    h.state().session().send(LoopCommand::Sim(dropout)).unwrap();
    click(&mut h, "Teleop");
    advance(&mut h, 0.6);
    let s = snap(&h);
    let glove = s.devices.iter().find(|d| d.name == "glove right").unwrap();
    assert!(matches!(glove.state, DeviceHealth::Stale(_)), "{glove:?}");
    assert!(s.alarms.iter().any(|(source, _)| *source == AlarmSource::GloveRight), "{:?}", s.alarms);
    assert!(h.query_by_label_contains("ALARM glove_right").is_some());
}

/// A real-clock session on the sim rig, with `observers` on its loop.
fn real_clock_session(dir: &Path, observers: Vec<Box<dyn dexloop::session::observer::TickObserver>>) -> LiveSession {
    let live = LiveSession::open(options(dir, ClockKind::Real, observers)).unwrap();
    let t0 = std::time::Instant::now();
    while live.snapshot().is_none() {
        assert!(t0.elapsed().as_secs() < 5, "no first tick");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    live
}

/// Tick start times of the loop, on the session clock.
struct TickTimes(Arc<std::sync::Mutex<Vec<u64>>>);

impl dexloop::session::observer::TickObserver for TickTimes {
    fn observe(&mut self, report: &dexloop::session::observer::TickReport) {
        self.0.lock().unwrap().push(report.now_ns);
    }
}

/// Set while the console's frame should take 2 s (a UI stuck in a slow draw).
static SLOW_FRAME: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

#[test]
fn a_console_frame_held_for_two_seconds_does_not_hold_the_loop() {
    let dir = tempfile::tempdir().unwrap();
    let times = Arc::new(std::sync::Mutex::new(Vec::new()));
    let live = real_clock_session(dir.path(), vec![Box::new(TickTimes(times.clone()))]);
    let app = ConsoleApp::new(live, &root().join("ui-assets")).unwrap();
    let mut h = Harness::builder().with_size(egui::vec2(1600.0, 1000.0)).build_ui_state(
        |ui, app: &mut ConsoleApp| {
            app.console_ui(ui);
            if SLOW_FRAME.swap(false, std::sync::atomic::Ordering::SeqCst) {
                std::thread::sleep(std::time::Duration::from_secs(2));
            }
        },
        app,
    );
    h.run_steps(1);
    let before = times.lock().unwrap().len();
    SLOW_FRAME.store(true, std::sync::atomic::Ordering::SeqCst);
    h.run_steps(1);
    let ticks: Vec<u64> = times.lock().unwrap()[before..].to_vec();
    // 2 s at 30 Hz is 60 ticks; a loop that waited on the frame would show one 2 s gap instead.
    // Bounds loose enough for a loaded 2-core CI machine, and far from a 2 s stall.
    assert!(ticks.len() >= 30, "{} ticks while the frame took 2 s", ticks.len());
    let worst_gap_ms = ticks.windows(2).map(|w| (w[1] - w[0]) as f64 / 1e6).fold(0.0, f64::max);
    assert!(worst_gap_ms < 1000.0, "the loop paused {worst_gap_ms:.0} ms while the console drew");
    eprintln!("console frame held 2 s: {} ticks, longest period {worst_gap_ms:.1} ms", ticks.len());
}

#[test]
fn a_stopped_control_loop_turns_the_console_red_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let live = real_clock_session(dir.path(), Vec::new());
    let t0 = std::time::Instant::now();
    let mut h = harness(ConsoleApp::new(live, &root().join("ui-assets")).unwrap());
    h.run_steps(1);
    let health = h.state().session().loop_health();
    assert!(health.stopped.is_none() && health.snapshot_age_s < 0.5, "{health:?}");
    assert!(h.query_by_label_contains("CONTROL LOOP STOPPED").is_none());
    // The loop ends (as it would on a panic): the console says so without waiting for shutdown.
    h.state().session().send(LoopCommand::Stop).unwrap();
    while h.state().session().loop_health().stopped.is_none() {
        assert!(t0.elapsed().as_secs() < 10, "the stop was never noticed");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    h.run_steps(1);
    assert!(h.query_by_label_contains("CONTROL LOOP STOPPED: the control thread has stopped").is_some());
}

#[test]
fn calibration_flow_saves_and_rl_panel_shows_its_learner() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = harness(console(dir.path()));
    click(&mut h, "Calibrate gloves");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    while !matches!(h.state().session().calibration(), dexloop::session::live::CalibrationStatus::Saved(_)) {
        assert!(std::time::Instant::now() < deadline, "calibration: {:?}", h.state().session().calibration());
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    h.run_steps(1);
    let calibration = dexloop::retarget::glove::GloveCalibration::load(&dir.path().join("calibration.toml")).unwrap();
    assert!(calibration.glove.starts_with("sim-glove-"), "{}", calibration.glove);
    assert!(h.query_by_label_contains("saved").is_some());

    assert!(h.query_by_label("no RL learner in this session").is_some());
    let slot = dexloop::devices::slot::LatestSlot::default();
    slot.put(RlView {
        phase: RlPhase::Joint,
        transitions: 1200,
        episodes: 9,
        critic_values: vec![-0.2, -0.1, -0.05],
        success_rate: vec![[0.0, 0.4], [5.0, 0.6]],
        critic_loss: vec![[0.0, 1.0], [200.0, 0.3]],
        actor_loss: vec![[200.0, 0.1]],
        alarm: None,
        eval_trial: None,
    });
    h.state_mut().session_mut().attach_rl(slot);
    h.run_steps(1);
    assert!(h.query_by_label("phase: joint training").is_some());
    assert!(h.query_by_label("1200 transitions, 9 episodes").is_some());
}

/// Wide enough for the recorder's counts label at any count, inside the side panel (px).
const COUNTS_MASK_WIDTH: f32 = 300.0;

/// Snapshots of the main screen: idle, recording, rollback selection, blending, alarm.
#[test]
fn main_screen_snapshots() {
    if !crate::wgpu_adapter("the console's snapshots, rendered by wgpu") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let app = console(dir.path());
    let mut h = Harness::builder()
        .with_size(egui::vec2(1600.0, 1000.0))
        .wgpu()
        .build_ui_state(|ui, app: &mut ConsoleApp| app.console_ui(ui), app);
    // Lavapipe is deterministic run to run; the tolerance absorbs anti-aliasing differences
    // between Mesa versions, not changes in what is drawn.
    let options = SnapshotOptions::new().threshold(1.0).max_failed_pixels(40);
    let mut results = egui_kittest::SnapshotResults::new();
    let mut shot = |h: &mut Harness<ConsoleApp>, name: &str| {
        h.run_steps(2);
        // The recorder thread's byte and frame counts depend on how far it got; the mask has a
        // fixed width, since the label's own width changes with the number of digits.
        let counts = h.query_by_label_contains(" frames, ").map(|n| n.rect());
        if let Some(rect) = counts {
            h.mask(egui::Rect::from_min_size(rect.min, egui::vec2(COUNTS_MASK_WIDTH, rect.height())));
        }
        results.add(h.try_snapshot_options(name, &options));
    };
    advance(&mut h, 1.0);
    shot(&mut h, "console_idle");
    click(&mut h, "Teleop");
    press(&mut h, Key::Enter);
    advance(&mut h, 2.0);
    shot(&mut h, "console_recording");
    press(&mut h, Key::Enter);
    policy_rollback_and_takeover_for_snapshots(&mut h, &mut shot);
    h.state().session().send(LoopCommand::Sim(SimAction::GloveDropout { side: Side::Left, duration_s: 5.0 })).unwrap();
    advance(&mut h, 0.6);
    press(&mut h, Key::Escape);
    advance(&mut h, 0.1);
    press(&mut h, Key::Escape);
    advance(&mut h, 0.2);
    assert_eq!(snap(&h).mode, Mode::EStop);
    shot(&mut h, "console_alarm");
    results.unwrap();
}

fn policy_rollback_and_takeover_for_snapshots(
    h: &mut Harness<ConsoleApp>,
    shot: &mut impl FnMut(&mut Harness<ConsoleApp>, &str),
) {
    click(h, "Run policy");
    advance(h, 4.0);
    for _ in 0..8 {
        press(h, Key::ArrowLeft);
    }
    shot(h, "console_rollback_selection");
    press(h, Key::R);
    advance(h, 3.0);
    click(h, "Sim: align hands");
    advance(h, 3.0);
    press(h, Key::Space);
    advance(h, 1.0);
    assert_eq!(snap(h).mode, Mode::Blend);
    shot(h, "console_blending");
}
