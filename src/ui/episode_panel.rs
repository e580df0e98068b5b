//! The episode panel: task and prompt, kind, timer and round; start/stop, discard, re-record and
//! the outcome labels; what the recorder is writing; and the session's episodes with their labels.

use crate::clock::ns_to_secs;
use crate::record::Outcome;
use crate::session::live::{EpisodeSettings, LiveSnapshot, OperatorAction};
use egui::RichText;

pub(crate) fn episode_ui(
    ui: &mut egui::Ui,
    snapshot: &LiveSnapshot,
    settings: &mut EpisodeSettings,
) -> Vec<OperatorAction> {
    let mut actions = Vec::new();
    ui.heading("Episode");
    let open = snapshot.open_episode.as_ref();
    egui::Grid::new("episode_settings").num_columns(2).show(ui, |ui| {
        let label = ui.label("task");
        ui.add_enabled(open.is_none(), egui::TextEdit::singleline(&mut settings.task).desired_width(180.0))
            .labelled_by(label.id);
        ui.end_row();
        let label = ui.label("prompt");
        ui.add_enabled(open.is_none(), egui::TextEdit::singleline(&mut settings.prompt).desired_width(180.0))
            .labelled_by(label.id);
        ui.end_row();
        let label = ui.label("round");
        ui.add_enabled(open.is_none(), egui::DragValue::new(&mut settings.dagger_round).range(0..=999))
            .labelled_by(label.id);
        ui.end_row();
    });
    match open {
        Some(e) => {
            let secs = ns_to_secs(snapshot.now_ns.saturating_sub(e.started_ns));
            ui.label(
                RichText::new(format!(
                    "REC episode {} ({}), {:.1} s, round {}",
                    e.index,
                    e.kind.name(),
                    secs,
                    e.dagger_round
                ))
                .color(egui::Color32::from_rgb(230, 60, 50))
                .strong(),
            );
            ui.label(format!("task {}: {}", e.task, e.prompt));
        }
        None => {
            ui.label("not recording");
        }
    }
    ui.horizontal_wrapped(|ui| {
        let toggle = if open.is_some() { "Stop episode (Enter)" } else { "Start episode (Enter)" };
        if ui.button(toggle).clicked() {
            actions.push(OperatorAction::ToggleEpisode);
        }
        if ui.add_enabled(open.is_some(), egui::Button::new("Discard (Backspace)")).clicked() {
            actions.push(OperatorAction::Discard);
        }
        if ui.add_enabled(open.is_some(), egui::Button::new("Re-record")).clicked() {
            actions.push(OperatorAction::Rerecord);
        }
    });
    ui.horizontal(|ui| {
        if ui.button("Success (S)").clicked() {
            actions.push(OperatorAction::Label(Outcome::Success));
        }
        if ui.button("Failure (F)").clicked() {
            actions.push(OperatorAction::Label(Outcome::Failure));
        }
    });
    recording_ui(ui, snapshot);
    session_list_ui(ui, snapshot);
    actions
}

fn recording_ui(ui: &mut egui::Ui, snapshot: &LiveSnapshot) {
    let r = &snapshot.recording;
    ui.separator();
    ui.strong("Recording");
    let file = r.file.as_ref().and_then(|f| f.file_name()).map(|f| f.to_string_lossy().into_owned());
    let file = file.unwrap_or_else(|| "-".into());
    ui.label(format!("file: {file}"));
    ui.label(format!("{:.1} MB, {} frames, {} dropped", r.bytes as f64 / 1e6, r.frames, r.dropped));
    if let Some(e) = &r.error {
        ui.colored_label(egui::Color32::from_rgb(230, 60, 50), e);
    }
}

fn session_list_ui(ui: &mut egui::Ui, snapshot: &LiveSnapshot) {
    ui.separator();
    let session = snapshot.recording.session_dir.file_name().map(|n| n.to_string_lossy().into_owned());
    ui.strong(format!("Session {}", session.unwrap_or_default()));
    egui::ScrollArea::vertical().max_height(160.0).show(ui, |ui| {
        egui::Grid::new("session_list").num_columns(5).striped(true).show(ui, |ui| {
            for h in ["#", "kind", "label", "frames", "s"] {
                ui.strong(h);
            }
            ui.end_row();
            for e in snapshot.episodes.iter().rev() {
                ui.monospace(format!("{:04}", e.index));
                ui.label(e.kind.map(|k| k.name()).unwrap_or("?"));
                ui.label(e.outcome.name());
                ui.monospace(e.frames.to_string());
                ui.monospace(format!("{:.1}", e.duration_s));
                ui.end_row();
            }
        });
    });
}
