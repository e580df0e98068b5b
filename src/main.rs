//! The dexloop binary: parse the command line and hand over to the library.

use clap::Parser;

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        // burn's GPU runtime logs every kernel it autotunes at info: only its warnings by default.
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,cubecl_runtime=warn,cubecl_wgpu=warn,burn_fusion=warn,zenoh=warn,zenoh_transport=warn,zenoh_link_tcp=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match dexloop::cli::run(dexloop::cli::Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("dexloop: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
