//! `[compute]`: the device the learners train on, by name (`compute::open` opens it).

use serde::{Deserialize, Serialize};

/// Where the learners train: the codec (Step 1), the Step 2 policy and the residual-RL learner.
/// Inference at the robot (the codec's decode in the control loop, the served actor) stays on the
/// CPU, so a slow or absent GPU never reaches the control loop.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ComputeConfig {
    /// `cpu` (burn's CPU backend) or `gpu` (burn's wgpu backend: a build with the `gpu` feature
    /// and a Vulkan, Metal or DX12 driver). `--device` on the training commands overrides it.
    pub device: ComputeDevice,
}

/// A training device, by the name the config and `--device` use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ComputeDevice {
    #[default]
    Cpu,
    Gpu,
}

impl ComputeDevice {
    pub fn name(self) -> &'static str {
        match self {
            ComputeDevice::Cpu => "cpu",
            ComputeDevice::Gpu => "gpu",
        }
    }
}

impl std::str::FromStr for ComputeDevice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "cpu" => Ok(ComputeDevice::Cpu),
            "gpu" => Ok(ComputeDevice::Gpu),
            other => Err(format!("unknown device \"{other}\": expected cpu or gpu")),
        }
    }
}
