//! The device panel: every tracker, glove, camera and the robot with its rate, sample age and
//! state, and the glove calibration flow.

use crate::devices::DeviceHealth;
use crate::session::live::{CalibrationStatus, DeviceRow, OperatorAction};
use egui::{Color32, RichText};

/// Colour and word of a device state.
fn state_text(state: &DeviceHealth) -> (RichText, Option<&str>) {
    match state {
        DeviceHealth::Ok => (RichText::new("ok").color(Color32::from_rgb(60, 190, 90)), None),
        DeviceHealth::Stale(why) => (RichText::new("stale").color(Color32::from_rgb(240, 180, 40)), Some(why)),
        DeviceHealth::Error(why) => (RichText::new("error").color(Color32::from_rgb(230, 60, 50)), Some(why)),
    }
}

pub(crate) fn devices_ui(ui: &mut egui::Ui, rows: &[DeviceRow]) {
    ui.heading("Devices");
    egui::Grid::new("devices").num_columns(4).striped(true).show(ui, |ui| {
        ui.strong("device");
        ui.strong("rate");
        ui.strong("age");
        ui.strong("state");
        ui.end_row();
        for row in rows {
            ui.label(&row.name);
            ui.monospace(format!("{:5.1} Hz", row.rate_hz));
            ui.monospace(row.age_s.map(|a| format!("{:4.0} ms", a * 1e3)).unwrap_or_else(|| "never".into()));
            let (text, reason) = state_text(&row.state);
            match reason {
                Some(why) => ui.label(text).on_hover_text(why),
                None => ui.label(text),
            };
            ui.end_row();
            if let Some(why) = reason {
                ui.label("");
                ui.small(why);
                ui.end_row();
            }
        }
    });
}

/// The calibration flow; returns the action when the operator starts it.
pub(crate) fn calibration_ui(ui: &mut egui::Ui, status: &CalibrationStatus, by_bridge: bool) -> Option<OperatorAction> {
    ui.heading("Glove calibration");
    let running = matches!(status, CalibrationStatus::Holding(_) | CalibrationStatus::Bridge(_));
    let clicked = ui.add_enabled(!running, egui::Button::new("Calibrate gloves")).clicked();
    match status {
        CalibrationStatus::Idle if by_bridge => {
            ui.label("the Wuji SDK's own flow, left then right, in the glove bridge")
        }
        CalibrationStatus::Idle => ui.label("flat, fist, spread: about 1.5 s each"),
        CalibrationStatus::Holding(pose) => {
            ui.label(RichText::new(format!("hold a {} hand", pose.name())).strong().size(18.0))
        }
        CalibrationStatus::Bridge(line) => ui.label(RichText::new(line).strong().size(16.0)),
        CalibrationStatus::Saved(path) => ui.label(format!("saved {} (applies at the next start)", path.display())),
        CalibrationStatus::Failed(why) => ui.colored_label(Color32::from_rgb(230, 60, 50), format!("failed: {why}")),
    };
    clicked.then_some(OperatorAction::Calibrate)
}
