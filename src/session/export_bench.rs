//! `dexloop bench export`: LeRobot export throughput on a freshly recorded scenario, in both
//! layouts (v2.1 and v3.0), with videos (where ffmpeg is installed) and with images.

use super::headless::{HeadlessOptions, run_headless};
use crate::config::SessionConfig;
use crate::dataset::lerobot::{ExportOptions, ExportReport, Format, ImageStorage, export_lerobot, ffmpeg_available};
use std::path::Path;

/// Record `scenario` on `rig` into a temporary folder, export it each way, delete it.
pub(crate) fn bench_export(rig: &Path, scenario: &Path, session: &SessionConfig) -> anyhow::Result<Vec<ExportReport>> {
    let dir = std::env::temp_dir().join(format!("dexloop-export-bench-{}", std::process::id()));
    let mut options = HeadlessOptions::new(rig.to_path_buf(), crate::config::paths::project_root().join(scenario));
    options.out = Some(dir.clone());
    options.session_name = Some("bench".into());
    run_headless(&options)?;
    let mut storages = vec![ImageStorage::Images];
    if ffmpeg_available() {
        storages.insert(0, ImageStorage::Video);
    }
    let mut reports = Vec::new();
    for format in [Format::V21, Format::V30] {
        for &storage in &storages {
            let mut export =
                ExportOptions::new(&dir.join("bench"), &dir.join(format!("{format}-{storage:?}")), storage);
            export.format = format;
            export.alpha_new = session.dagger.alpha_new;
            export.fps = session.control.rate_hz.round() as u32;
            reports.push(export_lerobot(&export)?);
        }
    }
    std::fs::remove_dir_all(&dir).ok();
    Ok(reports)
}
