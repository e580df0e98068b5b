//! The simulated robot: every joint servos towards its command with a first-order lag, reports its
//! state at its own rate with measurement noise, and never leaves its joint limits. On the physics
//! rig the same robot moves in MuJoCo instead: its actuators track the command and its state is
//! what physics gives, stepped to each clock reading.

use super::noise;
use crate::clock::{NS_PER_S, ns_to_secs};
use crate::config::SimRobotConfig;
use crate::devices::{Robot, RobotState, Stamped};
use crate::layout::{JOINT_DIM, JointLimits, JointVector};
use crate::physics::PhysicsWorld;

const STREAM_STATE_NOISE: u64 = 31;

/// Faults a scenario can inject into the simulated robot.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct RobotFaults {
    /// The robot stops reporting state (a dead link) until this time.
    pub silent_until_ns: u64,
    /// The robot's own e-stop is pressed.
    pub estop: bool,
}

/// Simulated joint-position-controlled robot.
pub struct SimRobot {
    config: SimRobotConfig,
    seed: u64,
    limits: JointLimits,
    /// True joint positions.
    q: JointVector,
    command: Option<JointVector>,
    integrated_to_ns: u64,
    period_ns: u64,
    faults: RobotFaults,
    /// The last state reported before a silence, so the reported age grows.
    last_report: Option<Stamped<RobotState>>,
    /// Present on the physics rig: the joints move in MuJoCo, not by the lag model.
    physics: Option<Box<PhysicsWorld>>,
}

impl SimRobot {
    pub fn new(config: SimRobotConfig, seed: u64, limits: JointLimits, start: JointVector, now_ns: u64) -> Self {
        let mut q = start;
        limits.clamp(&mut q);
        SimRobot {
            period_ns: (NS_PER_S as f64 / config.state_rate_hz).round() as u64,
            config,
            seed,
            limits,
            q,
            command: None,
            integrated_to_ns: now_ns,
            faults: RobotFaults::default(),
            last_report: None,
            physics: None,
        }
    }

    /// Move in `world` instead of by the lag model (the world starts in this robot's posture).
    pub fn with_physics(mut self, mut world: PhysicsWorld) -> Self {
        world.set_posture(&self.q);
        self.q = world.joint_positions();
        self.physics = Some(Box::new(world));
        self
    }

    pub fn state_rate_hz(&self) -> f64 {
        self.config.state_rate_hz
    }

    /// The physics world, on the physics rig.
    pub fn physics(&self) -> Option<&PhysicsWorld> {
        self.physics.as_deref()
    }

    pub(crate) fn faults_mut(&mut self) -> &mut RobotFaults {
        &mut self.faults
    }

    /// True (noise-free) joint positions, for the simulated world and cameras.
    pub fn true_q(&self) -> &JointVector {
        &self.q
    }

    /// Advance the servo dynamics to `t_ns` (exact solution of the first-order lag).
    fn integrate_to(&mut self, t_ns: u64) {
        if t_ns <= self.integrated_to_ns {
            return;
        }
        let dt = ns_to_secs(t_ns - self.integrated_to_ns);
        self.integrated_to_ns = t_ns;
        if let Some(world) = self.physics.as_deref_mut() {
            world.step_to(t_ns);
            self.q = world.joint_positions();
            return;
        }
        let Some(cmd) = self.command else { return };
        let k = 1.0 - (-dt / self.config.lag_s).exp();
        for i in 0..JOINT_DIM {
            self.q[i] += k * (cmd[i] - self.q[i]);
        }
        self.limits.clamp(&mut self.q);
    }
}

impl Robot for SimRobot {
    fn state(&mut self, now_ns: u64) -> Option<Stamped<RobotState>> {
        let sample_ns = now_ns / self.period_ns.max(1) * self.period_ns.max(1);
        if now_ns < self.faults.silent_until_ns {
            return self.last_report.clone();
        }
        self.integrate_to(sample_ns);
        let index = sample_ns / self.period_ns.max(1);
        let mut measured = self.q;
        for i in 0..JOINT_DIM {
            measured[i] += self.config.noise_rad * noise::normal(self.seed, STREAM_STATE_NOISE + i as u64, index);
        }
        let report = Stamped::new(sample_ns, RobotState { q: measured, estop: self.faults.estop, fault: None });
        self.last_report = Some(report.clone());
        Some(report)
    }

    fn send_command(&mut self, q: &JointVector, now_ns: u64) {
        self.integrate_to(now_ns);
        if q.is_finite() {
            let mut q = *q;
            self.limits.clamp(&mut q);
            self.command = Some(q);
            if let Some(world) = self.physics.as_deref_mut() {
                world.set_command(&q);
            }
        }
    }
}

/// One simulated robot shared by the control loop and the scenario.
pub type SharedRobot = super::Shared<SimRobot>;

impl Robot for SharedRobot {
    fn state(&mut self, now_ns: u64) -> Option<Stamped<RobotState>> {
        self.with(|r| r.state(now_ns))
    }

    fn send_command(&mut self, q: &JointVector, now_ns: u64) {
        self.with(|r| r.send_command(q, now_ns))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot() -> SimRobot {
        let limits = JointLimits { lower: JointVector([-1.0; JOINT_DIM]), upper: JointVector([1.0; JOINT_DIM]) };
        let cfg = SimRobotConfig { lag_s: 0.05, noise_rad: 0.0, state_rate_hz: 100.0 };
        SimRobot::new(cfg, 1, limits, JointVector::zeros(), 0)
    }

    #[test]
    fn follows_commands_with_lag_and_limits() {
        let mut r = robot();
        r.send_command(&JointVector([2.0; JOINT_DIM]), 0);
        let s = r.state(50_000_000).unwrap();
        // One time constant: 63% of the way to the clamped target of 1.0.
        assert!((s.value.q[0] - (1.0 - (-1.0f64).exp())).abs() < 1e-9);
        let s = r.state(2_000_000_000).unwrap();
        assert!(s.value.q[0] <= 1.0 && s.value.q[0] > 0.999);
    }

    #[test]
    fn silence_repeats_the_old_state() {
        let mut r = robot();
        let first = r.state(10_000_000).unwrap();
        r.faults_mut().silent_until_ns = 1_000_000_000;
        assert_eq!(r.state(500_000_000).unwrap().capture_ns, first.capture_ns);
    }
}
