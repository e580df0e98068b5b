//! The keyboard map. Operators wear gloves, so every frequent action is one key; the same table
//! is shown in the console and in the README.

use egui::Key;

/// What a key does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConsoleKey {
    Takeover,
    ToggleEpisode,
    Success,
    Failure,
    Discard,
    ScrubEarlier,
    ScrubLater,
    Rollback,
    HoldOrEStop,
}

/// Key, action and what the console says about it.
pub(crate) const KEY_MAP: [(Key, ConsoleKey, &str); 9] = [
    (Key::Space, ConsoleKey::Takeover, "take over (blend to your hands)"),
    (Key::Enter, ConsoleKey::ToggleEpisode, "start / stop episode"),
    (Key::S, ConsoleKey::Success, "label success"),
    (Key::F, ConsoleKey::Failure, "label failure"),
    (Key::Backspace, ConsoleKey::Discard, "discard episode (asks first)"),
    (Key::ArrowLeft, ConsoleKey::ScrubEarlier, "rollback point earlier"),
    (Key::ArrowRight, ConsoleKey::ScrubLater, "rollback point later"),
    (Key::R, ConsoleKey::Rollback, "roll back to the point"),
    (Key::Escape, ConsoleKey::HoldOrEStop, "hold; again: e-stop"),
];

/// Keys pressed this frame, in map order.
pub fn pressed(input: &egui::InputState) -> Vec<ConsoleKey> {
    KEY_MAP.iter().filter(|(key, _, _)| input.key_pressed(*key)).map(|(_, action, _)| *action).collect()
}

/// The key map as a table.
pub(crate) fn key_map_ui(ui: &mut egui::Ui) {
    egui::Grid::new("key_map").num_columns(2).striped(true).show(ui, |ui| {
        for (key, _, what) in KEY_MAP {
            ui.monospace(key.name());
            ui.label(what);
            ui.end_row();
        }
    });
}
