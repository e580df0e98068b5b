//! The operator console's integration tests in one binary (features `gui` and `codec`): the panels
//! and keys through egui_kittest on software Vulkan, and residual RL driven from the console.
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../common/mod.rs"]
mod common;

mod console;
mod rl_live;

/// Whether wgpu finds an adapter for the snapshot renderer (Mesa's software Vulkan in CI); without
/// one the snapshot check is skipped and says so.
fn wgpu_adapter(check: &str) -> bool {
    let runtime = tokio::runtime::Builder::new_current_thread().build().unwrap();
    let found = runtime.block_on(async {
        let instance = egui_kittest::wgpu::default_wgpu_setup().new_instance().await;
        !instance.enumerate_adapters(eframe::wgpu::Backends::all()).await.is_empty()
    });
    if !found {
        common::skipped(check, "a Vulkan or GL adapter, e.g. `apt-get install mesa-vulkan-drivers`");
    }
    found
}
