//! The device the learners train on, chosen at run time (`[compute] device`, `--device`): burn's
//! CPU backend (flex), or a GPU through burn's wgpu backend (feature `gpu`: Vulkan, Metal, DX12).
//! The GPU is opened once per process (burn's wgpu runtime cannot be set up twice), and a GPU that
//! cannot be opened is an error in words, never a fallback to the CPU behind the user's back.

use crate::config::ComputeDevice;
use burn::tensor::Device;

#[derive(Debug, Clone, thiserror::Error)]
pub enum ComputeError {
    #[error(
        "device gpu needs a build with the `gpu` feature (cargo build --release --features gpu); this build has only the CPU backend"
    )]
    NotBuilt,
    #[error(
        "no GPU for burn's wgpu backend: {0}. Install a Vulkan driver (the vendor's, or Debian's mesa-vulkan-drivers for the software one) and check it with `vulkaninfo --summary`"
    )]
    NoAdapter(String),
}

/// The device `choice` names, opened.
pub fn open(choice: ComputeDevice) -> Result<Device, ComputeError> {
    match choice {
        ComputeDevice::Cpu => Ok(Device::flex()),
        ComputeDevice::Gpu => gpu().map(|(device, _)| device),
    }
}

/// What a device is, for cards and reports: the backend, and the CPU features or the GPU adapter
/// its kernels depend on (results repeat bit for bit only on the same of both).
pub fn describe(device: &Device) -> String {
    #[cfg(feature = "gpu")]
    if let Some(Ok((gpu, adapter))) = GPU.get()
        && (gpu == device || gpu.clone().autodiff() == *device)
    {
        return adapter.clone();
    }
    let _ = device;
    cpu_description()
}

fn cpu_description() -> String {
    format!("burn 0.22.1 flex on {}", cpu_features())
}

/// The CPU's architecture and the vector features its kernels dispatch on.
pub(crate) fn cpu_features() -> String {
    #[allow(unused_mut)]
    let mut features: Vec<&str> = Vec::new();
    #[cfg(target_arch = "x86_64")]
    for (name, present) in [
        ("avx2", std::arch::is_x86_feature_detected!("avx2")),
        ("fma", std::arch::is_x86_feature_detected!("fma")),
        ("avx512f", std::arch::is_x86_feature_detected!("avx512f")),
    ] {
        if present {
            features.push(name);
        }
    }
    format!("{} [{}]", std::env::consts::ARCH, features.join(" "))
}

/// The process's GPU and its description (or why there is none), from the first `open`.
#[cfg(feature = "gpu")]
static GPU: std::sync::OnceLock<Result<(Device, String), ComputeError>> = std::sync::OnceLock::new();

#[cfg(feature = "gpu")]
fn gpu() -> Result<(Device, String), ComputeError> {
    GPU.get_or_init(|| {
        let (device, setup) =
            Device::wgpu_options().init_with_setup().map_err(|e| ComputeError::NoAdapter(e.to_string()))?;
        let info = setup.adapter.get_info();
        let adapter = format!(
            "burn 0.22.1 wgpu on {} ({:?}, {:?}; driver {} {})",
            info.name, info.backend, info.device_type, info.driver, info.driver_info
        );
        Ok((device, adapter))
    })
    .clone()
}

#[cfg(not(feature = "gpu"))]
fn gpu() -> Result<(Device, String), ComputeError> {
    Err(ComputeError::NotBuilt)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cpu_is_burns_flex_backend_and_says_so() {
        let device = open(ComputeDevice::Cpu).unwrap();
        assert_eq!(device, Device::flex());
        assert!(describe(&device).starts_with("burn 0.22.1 flex on "), "{}", describe(&device));
    }

    #[test]
    fn device_names_parse_and_a_wrong_one_is_named() {
        assert_eq!("gpu".parse::<ComputeDevice>(), Ok(ComputeDevice::Gpu));
        assert_eq!("cpu".parse::<ComputeDevice>(), Ok(ComputeDevice::Cpu));
        let err = "cuda".parse::<ComputeDevice>().unwrap_err();
        assert!(err.contains("\"cuda\"") && err.contains("cpu or gpu"), "{err}");
    }
}
