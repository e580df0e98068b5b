//! The console in a native window (eframe, wgpu renderer).

use super::app::ConsoleApp;
use super::assets::assets_dir;
use crate::session::live::{LiveOptions, LiveSession};
use std::time::{Duration, Instant};

/// Initial window size (points).
const WINDOW_SIZE: [f32; 2] = [1600.0, 1000.0];

/// Whether a window can open here: an X11 or Wayland display is named in the environment.
pub fn display_available() -> bool {
    ["DISPLAY", "WAYLAND_DISPLAY"].iter().any(|v| std::env::var_os(v).is_some_and(|s| !s.is_empty()))
}

/// The console app plus the window's own concerns.
struct WindowApp {
    console: ConsoleApp,
    /// Close the window at this time (for unattended runs).
    close_at: Option<Instant>,
}

impl eframe::App for WindowApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        self.console.console_ui(ui);
        if self.console.frames_drawn() == 1 {
            tracing::info!("console: first frame drawn (devices, alignment, cameras, timeline, episode, RL panels)");
        }
        if self.close_at.is_some_and(|t| Instant::now() >= t) {
            ui.ctx().send_viewport_cmd(egui::ViewportCommand::Close);
        }
    }
}

/// Open the session and show the console until the window closes (or `close_after` passes).
/// Closing finishes the open episode (kept, unlabelled).
pub fn run_console(options: LiveOptions, close_after: Option<Duration>) -> anyhow::Result<()> {
    let session = LiveSession::open(options)?;
    let console = ConsoleApp::new(session, &assets_dir())?;
    let app = WindowApp { console, close_at: close_after.map(|d| Instant::now() + d) };
    let native = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default().with_title("dexloop operator console").with_inner_size(WINDOW_SIZE),
        renderer: eframe::Renderer::Wgpu,
        ..Default::default()
    };
    eframe::run_native("dexloop", native, Box::new(move |_cc| Ok(Box::new(app))))
        .map_err(|e| anyhow::anyhow!("the console window failed: {e}"))
}
