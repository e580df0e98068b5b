//! The operator console: one screen over a [`LiveSession`]. It renders the session's newest
//! snapshot and turns keys and clicks into [`OperatorAction`]s; every decision about what an
//! action does lives in the session engine.

use super::alignment_view::AlignmentView;
use super::assets::SkeletonStyle;
use super::keys::{ConsoleKey, key_map_ui, pressed};
use super::textures::ImageTextures;
use super::timeline::Timeline;
use super::{camera_views, devices_panel, episode_panel, rl_panel};
use crate::record::Outcome;
use crate::session::live::{LiveSession, LiveSnapshot, OperatorAction};
use egui::{Color32, Key, RichText};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

/// How often a console over a running loop redraws when nothing else asks it to (the loop's rate).
const LIVE_REPAINT: Duration = Duration::from_millis(33);
/// Simulated operator's alignment speed when the sim button asks it to match the robot (rad/s).
const SIM_ALIGN_SPEED_RAD_PER_S: f64 = 1.5;

/// The console's state besides the session: what is selected, pending or being shown.
pub struct ConsoleApp {
    session: LiveSession,
    alignment: AlignmentView,
    timeline: Timeline,
    textures: ImageTextures,
    /// An action that loses data, waiting for the operator to confirm.
    pending: Option<OperatorAction>,
    /// The last action that could not be carried out, and why.
    message: Option<String>,
    frames_drawn: u64,
}

impl ConsoleApp {
    /// A console over `session`, drawing with the assets in `assets_dir`.
    pub fn new(session: LiveSession, assets_dir: &Path) -> anyhow::Result<ConsoleApp> {
        let style = SkeletonStyle::load(assets_dir)?;
        let alignment = AlignmentView::new(session.hand_model(), style);
        Ok(ConsoleApp {
            session,
            alignment,
            timeline: Timeline::default(),
            textures: ImageTextures::default(),
            pending: None,
            message: None,
            frames_drawn: 0,
        })
    }

    pub fn session(&self) -> &LiveSession {
        &self.session
    }

    pub fn session_mut(&mut self) -> &mut LiveSession {
        &mut self.session
    }

    /// Hand the session back (the console closes).
    pub(crate) fn into_session(self) -> LiveSession {
        self.session
    }

    /// The selected rollback point (s back).
    pub fn rollback_offset_s(&self) -> f64 {
        self.timeline.offset_s
    }

    /// The data-losing action waiting for confirmation, if any.
    pub fn pending_confirmation(&self) -> Option<&OperatorAction> {
        self.pending.as_ref()
    }

    /// The last refusal shown to the operator.
    pub fn message(&self) -> Option<&str> {
        self.message.as_deref()
    }

    pub(crate) fn frames_drawn(&self) -> u64 {
        self.frames_drawn
    }

    /// Ask for an action; one that loses data waits for confirmation.
    pub fn request(&mut self, action: OperatorAction) {
        if action.loses_data() && self.pending.is_none() {
            self.pending = Some(action);
        } else {
            self.perform(action);
        }
    }

    fn perform(&mut self, action: OperatorAction) {
        self.message = self.session.act(&action).err().map(|e| format!("{e:#}"));
    }

    fn confirm(&mut self, yes: bool) {
        if let Some(action) = self.pending.take()
            && yes
        {
            self.perform(action);
        }
    }

    fn handle_keys(&mut self, ctx: &egui::Context, snapshot: &LiveSnapshot) {
        // Typing a task or prompt must not press keys.
        if ctx.egui_wants_keyboard_input() {
            return;
        }
        if self.pending.is_some() {
            let (yes, no) = ctx.input(|i| (i.key_pressed(Key::Y), i.key_pressed(Key::N)));
            if yes || no {
                self.confirm(yes);
            }
        }
        // J only means something when the session trains a residual (so it is not in the key map).
        if self.pending.is_none()
            && ctx.input(|i| i.key_pressed(rl_panel::JOINT_KEY))
            && self.session.rl_view().is_some()
        {
            self.request(OperatorAction::StartJointTraining);
        }
        for key in ctx.input(pressed) {
            if self.pending.is_some() && key != ConsoleKey::HoldOrEStop {
                continue;
            }
            let action = match key {
                ConsoleKey::Takeover => OperatorAction::Takeover,
                ConsoleKey::ToggleEpisode => OperatorAction::ToggleEpisode,
                ConsoleKey::Success => OperatorAction::Label(Outcome::Success),
                ConsoleKey::Failure => OperatorAction::Label(Outcome::Failure),
                ConsoleKey::Discard => OperatorAction::Discard,
                ConsoleKey::Rollback => {
                    OperatorAction::Rollback { offset_s: self.timeline.point_s(snapshot.rollback_span_s) }
                }
                ConsoleKey::HoldOrEStop => {
                    // Safety first: Esc always stops, and drops a pending question.
                    self.pending = None;
                    OperatorAction::HoldOrEStop
                }
                ConsoleKey::ScrubEarlier | ConsoleKey::ScrubLater => {
                    let steps = if key == ConsoleKey::ScrubEarlier { 1.0 } else { -1.0 };
                    self.timeline.scrub(steps, snapshot.rollback_span_s);
                    continue;
                }
            };
            self.request(action);
        }
    }

    /// Draw the whole console into `ui` and handle this frame's input.
    pub fn console_ui(&mut self, ui: &mut egui::Ui) {
        let ctx = ui.ctx().clone();
        let snapshot = self.session.snapshot().unwrap_or_else(|| Arc::new(LiveSnapshot::empty()));
        self.handle_keys(&ctx, &snapshot);
        let mut actions = Vec::new();
        egui::Panel::top("status").show(ui, |ui| actions.extend(self.status_ui(ui, &snapshot)));
        egui::Panel::left("devices").default_size(330.0).show(ui, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| {
                devices_panel::devices_ui(ui, &snapshot.devices);
                ui.separator();
                actions.extend(devices_panel::calibration_ui(
                    ui,
                    &self.session.calibration(),
                    self.session.calibration_by_bridge(),
                ));
                ui.separator();
                ui.heading("Keys");
                key_map_ui(ui);
                ui.separator();
                ui.heading("Events");
                for line in &snapshot.recent_events {
                    ui.small(line);
                }
            });
        });
        egui::Panel::right("episode").default_size(340.0).show(ui, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| {
                actions.extend(episode_panel::episode_ui(ui, &snapshot, self.session.settings_mut()));
                ui.separator();
                actions.extend(rl_panel::rl_ui(ui, self.session.rl_view().as_ref()));
            });
        });
        egui::Panel::bottom("timeline").show(ui, |ui| {
            actions.extend(self.timeline.timeline_ui(ui, &snapshot, &mut self.textures));
        });
        egui::CentralPanel::default().show(ui, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| {
                self.alignment.alignment_ui(ui, snapshot.frame.as_ref());
                ui.separator();
                camera_views::cameras_ui(ui, &snapshot.cameras, &mut self.textures);
            });
        });
        self.confirmation_ui(&ctx);
        for action in actions {
            self.request(action);
        }
        if !self.session.is_stepped() {
            ctx.request_repaint_after(LIVE_REPAINT);
        }
        self.frames_drawn += 1;
    }

    /// Mode, alarms and the mode buttons.
    fn status_ui(&self, ui: &mut egui::Ui, snapshot: &LiveSnapshot) -> Vec<OperatorAction> {
        let mut actions = Vec::new();
        ui.horizontal(|ui| {
            let mode = RichText::new(format!("MODE {}", snapshot.mode.name().to_uppercase())).size(22.0).strong();
            ui.label(mode);
            let health = self.session.loop_health();
            ui.label(format!(
                "rig {}  t {:.1} s  chunks {}  snapshot {:.0} ms old",
                self.session.rig_name(),
                snapshot.elapsed_s,
                snapshot.policy_chunks,
                health.snapshot_age_s * 1e3
            ));
            ui.label(policy_timing_text(&snapshot.policy_timing));
            if let Some(why) = health.stopped {
                let text = RichText::new(format!("CONTROL LOOP STOPPED: {why}")).color(Color32::WHITE).strong();
                egui::Frame::new().fill(Color32::from_rgb(200, 30, 30)).inner_margin(4.0).show(ui, |ui| ui.label(text));
            }
            if let Some((aligned, error)) = snapshot.last_takeover {
                ui.label(format!("last takeover {} ({error:.3} rad)", if aligned { "aligned" } else { "NOT aligned" }));
            }
        });
        ui.horizontal_wrapped(|ui| {
            let buttons = [
                ("Teleop", OperatorAction::EngageTeleop),
                ("Run policy", OperatorAction::RunPolicy),
                ("Take over (Space)", OperatorAction::Takeover),
                ("Hold / e-stop (Esc)", OperatorAction::HoldOrEStop),
                ("Release e-stop", OperatorAction::ReleaseEStop),
            ];
            for (label, action) in buttons {
                if ui.button(label).clicked() {
                    actions.push(action);
                }
            }
            if self.session.is_simulated() {
                ui.separator();
                if ui.button("Sim: align hands").clicked() {
                    actions.push(OperatorAction::SimAlignOperator { speed_rad_per_s: SIM_ALIGN_SPEED_RAD_PER_S });
                }
                if ui.button("Sim: free hands").clicked() {
                    actions.push(OperatorAction::SimFreeOperator);
                }
            }
        });
        for (source, message) in &snapshot.alarms {
            let text = RichText::new(format!("ALARM {}: {message}", source.name())).color(Color32::WHITE).strong();
            egui::Frame::new().fill(Color32::from_rgb(200, 30, 30)).inner_margin(4.0).show(ui, |ui| {
                ui.set_min_width(ui.available_width());
                ui.label(text);
            });
        }
        if let Some(m) = &self.message {
            ui.colored_label(Color32::from_rgb(240, 180, 40), m);
        }
        actions
    }

    fn confirmation_ui(&mut self, ctx: &egui::Context) {
        let Some(action) = &self.pending else { return };
        let question = match action {
            OperatorAction::Rerecord => "Re-record? The open episode's file is deleted and a new one starts.",
            _ => "Discard the open episode? Its file is deleted.",
        };
        let mut answer = None;
        egui::Modal::new(egui::Id::unique("confirm")).show(ctx, |ui| {
            ui.heading("Confirm");
            ui.label(question);
            ui.horizontal(|ui| {
                if ui.button("Yes, delete it (Y)").clicked() {
                    answer = Some(true);
                }
                if ui.button("Keep it (N)").clicked() {
                    answer = Some(false);
                }
            });
        });
        if let Some(yes) = answer {
            self.confirm(yes);
        }
    }
}

/// The policy's latency budget in one line: execution mode, turnaround, holds, splice drops.
fn policy_timing_text(t: &crate::session::live::PolicyTimingView) -> String {
    let ms = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{v:.0}"));
    let mut text = format!(
        "{} chunks: turnaround {} ms (p95 {})  holds {}",
        t.execution,
        ms(t.last_turnaround_ms),
        ms(t.p95_turnaround_ms),
        t.hold_ticks
    );
    if let Some(d) = t.last_dropped_frames {
        text += &format!("  spliced at frame {d}");
    }
    text
}
