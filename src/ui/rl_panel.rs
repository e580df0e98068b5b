//! Where the residual-RL panel sits: the learner's phase, counts, critic values and the
//! success-rate curve, from the view model the learner publishes ([`RlView`]).

use crate::session::live::OperatorAction;
use crate::session::rl_view::{RlPhase, RlView};

/// Height of the small plots (points).
const PLOT_HEIGHT: f32 = 48.0;

/// Starts joint training; shown in the panel, not in the main key map.
pub(crate) const JOINT_KEY: egui::Key = egui::Key::J;

/// The panel; returns the operator's request to start joint training.
pub(crate) fn rl_ui(ui: &mut egui::Ui, view: Option<&RlView>) -> Option<OperatorAction> {
    ui.heading("Residual RL");
    let Some(view) = view else {
        ui.label("no RL learner in this session");
        return None;
    };
    let mut action = None;
    match view.eval_trial {
        Some([trial, of]) => ui.label(format!("phase: {} (trial {trial} of {of}, no noise)", view.phase.name())),
        None => ui.label(format!("phase: {}", view.phase.name())),
    };
    ui.label(format!("{} transitions, {} episodes", view.transitions, view.episodes));
    if let Some(alarm) = &view.alarm {
        ui.colored_label(ui.visuals().error_fg_color, alarm);
    }
    if !matches!(view.phase, RlPhase::Joint)
        && ui.button(format!("Start joint training ({})", JOINT_KEY.name())).clicked()
    {
        action = Some(OperatorAction::StartJointTraining);
    }
    ui.small("S / F: label the episode success / failure");
    let critic: Vec<[f64; 2]> = view.critic_values.iter().enumerate().map(|(i, q)| [i as f64, *q]).collect();
    sparkline_ui(ui, "critic Q1 this episode", &critic);
    sparkline_ui(ui, "success rate", &view.success_rate);
    sparkline_ui(ui, "critic loss", &view.critic_loss);
    sparkline_ui(ui, "actor loss", &view.actor_loss);
    action
}

/// A line through `points` scaled to its own range, with the newest value as text.
fn sparkline_ui(ui: &mut egui::Ui, name: &str, points: &[[f64; 2]]) {
    let newest = points.last().map(|p| format!("{:.3}", p[1])).unwrap_or_else(|| "-".into());
    ui.label(format!("{name}: {newest}"));
    let (rect, _) = ui.allocate_exact_size(egui::vec2(ui.available_width(), PLOT_HEIGHT), egui::Sense::hover());
    let painter = ui.painter_at(rect);
    painter.rect_filled(rect, 2.0, ui.visuals().extreme_bg_color);
    let finite: Vec<[f64; 2]> = points.iter().copied().filter(|p| p[0].is_finite() && p[1].is_finite()).collect();
    if finite.len() < 2 {
        return;
    }
    let range = |k: usize| {
        let lo = finite.iter().map(|p| p[k]).fold(f64::MAX, f64::min);
        let hi = finite.iter().map(|p| p[k]).fold(f64::MIN, f64::max);
        (lo, (hi - lo).max(1e-12))
    };
    let ((x0, dx), (y0, dy)) = (range(0), range(1));
    let line: Vec<egui::Pos2> = finite
        .iter()
        .map(|p| {
            let x = rect.left() + ((p[0] - x0) / dx) as f32 * rect.width();
            let y = rect.bottom() - ((p[1] - y0) / dy) as f32 * rect.height();
            egui::pos2(x, y)
        })
        .collect();
    painter.add(egui::Shape::line(line, egui::Stroke::new(1.5, ui.visuals().strong_text_color())));
}
