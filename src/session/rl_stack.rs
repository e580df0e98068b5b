//! The residual-RL runtime of one run on a sim grasp task, shared by the live console
//! (`session::live::rl`) and the headless experiment (`experiment::residual_rl`): the task's frozen
//! reference on a local policy server, the openpi client to it, the residual serving step around
//! the client as a `PolicySource`, and the `rl-learner` thread feeding it snapshots. The codec is
//! loaded once and shared by every part that encodes or decodes.

use crate::codec::ActionCodec;
use crate::config::SessionConfig;
use crate::devices::slot::LatestSlot;
use crate::latent::LatentDecoder;
use crate::layout::{JOINT_DIM, JointVector, LATENT_DIM, Side};
use crate::policy::observation::Observation;
use crate::policy::synergy_task_policy::SynergyTaskPolicy;
use crate::policy::{ClientOptions, OpenpiClient, ServeOptions, ServerHandle, SimPolicy, serve};
use crate::rl::learner::{Learner, LearnerFaultPlan};
use crate::rl::learner_link::{LearnerLink, SharedLearner};
use crate::rl::matching::{RawMatch, match_raw_to_latent};
use crate::rl::noise::ExplorationNoise;
use crate::rl::policy_source::{ResidualPolicySource, ServingView};
use crate::rl::replay::{LoadReport, ReplayBuffer, StepDims};
use crate::rl::residual::ResidualSpace;
use crate::rl::serving::ResidualServing;
use crate::rl::td3::{LearnerDims, Td3};
use crate::session::station::LoadedRig;
use crate::sim::synergy_task::{EPISODE_FRAMES, SynergyScene, SynergyTaskKind};
use anyhow::Context;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::Arc;

/// Scenes of the raw baseline's matching run (their own stream, apart from training and eval).
const MATCH_SCENE_SEED: u64 = 0xE7A1 ^ 0x3A7C;

/// Which residual the learner trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ResidualVariant {
    /// In the codec's latent space (the method).
    Latent,
    /// In joint space, noise and bound matched through the decoder (the baseline).
    Raw,
}

/// What one residual-RL run trains: the task, the residual's space, the codec folder (the
/// reference's latent space).
#[derive(Clone, Debug)]
pub struct ResidualRun {
    pub task: SynergyTaskKind,
    pub variant: ResidualVariant,
    pub codec: PathBuf,
    /// The learner's replay file: loaded when it exists (a resumed run), appended to after every
    /// labelled episode. `None` keeps the buffer in memory only.
    pub replay: Option<PathBuf>,
    /// Where the learner runs.
    pub learner: LearnerPlace,
}

/// Where a run's residual learner runs.
#[derive(Clone, Debug, Default)]
pub enum LearnerPlace {
    /// Its own `rl-learner` thread in this process (the single-station default).
    #[default]
    InProcess,
    /// One in-process learner that several runs take turns on: the single-process reference of a
    /// fleet of stations on one learner. Its replay buffer stays in memory; `replay` is not used.
    Shared(SharedLearner),
    /// The fleet's remote learner (`dexloop learner serve`); the learner host keeps the replay
    /// data then, and `replay` is not used.
    Remote(crate::config::FleetConfig),
}

/// The residual source shared by the loop of each episode's station and its driver.
pub(crate) type SharedSource = crate::control::SharedPolicy<ResidualPolicySource<OpenpiClient>>;

/// The running stack of one run. The scene of each episode goes into `scenes` before it starts.
pub(crate) struct ResidualStack {
    pub scenes: LatestSlot<SynergyScene>,
    pub source: SharedSource,
    pub learner: Box<dyn LearnerLink>,
    pub server: ServerHandle,
    pub matched: Option<RawMatch>,
    /// What the replay file held at start (all zero for a fresh run).
    pub resumed: LoadReport,
    /// The serving side's view for the console, published by the control thread.
    pub view: LatestSlot<ServingView>,
}

impl ResidualStack {
    /// Load the run's codec and start everything; `session.rl.scope` should be the task's.
    pub fn start(
        rig: &LoadedRig,
        run: &ResidualRun,
        session: &SessionConfig,
        seed: u64,
        faults: LearnerFaultPlan,
    ) -> anyhow::Result<Self> {
        let codec = Arc::new(
            ActionCodec::load(&run.codec).with_context(|| format!("loading the codec in {}", run.codec.display()))?,
        );
        Self::start_with(rig, run, codec, session, seed, faults)
    }

    /// Start everything over a codec already loaded (one load serves every seed of a run).
    pub(crate) fn start_with(
        rig: &LoadedRig,
        run: &ResidualRun,
        codec: Arc<ActionCodec>,
        session: &SessionConfig,
        seed: u64,
        faults: LearnerFaultPlan,
    ) -> anyhow::Result<Self> {
        // The critic values the C frames from a chunk's start (Table model_zoo (d)); a spliced
        // chunk runs other frames, so its transition would not be the one learnt from.
        anyhow::ensure!(
            session.policy.execution == crate::config::ChunkExecution::Sync,
            "residual RL needs policy.execution = \"sync\" (the session says \"{}\"): its transitions are the C frames from each chunk's start",
            session.policy.execution.name()
        );
        let rl = &session.rl;
        let start = rest_posture(rig)?;
        let (serving, space, matched) = serving_for(&codec, run.task, run.variant, session, seed, start)?;
        let width = space.width();
        let scenes = LatestSlot::default();
        let policy = SynergyTaskPolicy::new(
            codec.clone(),
            scenes.clone(),
            rl.rl_token_dim,
            &session.chunk,
            session.control.rate_hz,
        );
        let server: ServerHandle = serve("127.0.0.1:0".parse()?, Box::new(policy), ServeOptions::default())?;
        let mut endpoint = rig.config.policy.clone();
        endpoint.url = server.url();
        let client = OpenpiClient::start(
            ClientOptions::new(endpoint, &session.chunk, &session.policy),
            Box::new(codec.clone()),
        )?;
        let dims = StepDims {
            token: rl.rl_token_dim,
            state: JOINT_DIM,
            reference: width,
            horizon: session.chunk.horizon,
            residual: width,
        };
        let spawn = |buffer: ReplayBuffer, seed: u64| {
            let device = crate::compute::open(session.compute.device)?;
            let td3 =
                Td3::new(space.clone(), LearnerDims { token: rl.rl_token_dim, state: JOINT_DIM }, rl, seed, &device);
            Learner::spawn(td3, buffer, rl, seed, faults).context("starting the rl-learner thread")
        };
        let (learner, resumed): (Box<dyn LearnerLink>, LoadReport) = match &run.learner {
            LearnerPlace::Remote(fleet) => {
                (remote_learner(fleet, run, &codec, space.clone(), dims)?, LoadReport::default())
            }
            LearnerPlace::Shared(shared) => {
                (shared.link(|| spawn(ReplayBuffer::new(dims, rl), shared.seed()))?, LoadReport::default())
            }
            LearnerPlace::InProcess => {
                let (buffer, resumed) = match &run.replay {
                    Some(path) => ReplayBuffer::open(path, dims, rl)
                        .with_context(|| format!("opening the replay file {}", path.display()))?,
                    None => (ReplayBuffer::new(dims, rl), LoadReport::default()),
                };
                (Box::new(spawn(buffer, seed)?), resumed)
            }
        };
        let source = ResidualPolicySource::new(client, serving, Box::new(codec), learner.actors())
            .with_critic(learner.critics());
        let view = source.view_slot();
        Ok(ResidualStack { scenes, source: SharedSource::new(source), learner, server, matched, resumed, view })
    }
}

/// The fleet's learner for this run (feature `fleet`).
fn remote_learner(
    fleet: &crate::config::FleetConfig,
    run: &ResidualRun,
    codec: &Arc<ActionCodec>,
    space: ResidualSpace,
    dims: StepDims,
) -> anyhow::Result<Box<dyn LearnerLink>> {
    #[cfg(feature = "fleet")]
    {
        let remote = crate::fleet::remote_learner::RemoteRun {
            policy_id: format!("synergy-{}", run.task.name()),
            codec_id: codec.card.codec_id(),
            space,
            dims,
        };
        Ok(Box::new(crate::fleet::remote_learner::RemoteLearner::start(fleet, remote)?))
    }
    #[cfg(not(feature = "fleet"))]
    {
        let _ = (run, codec, space, dims);
        anyhow::bail!("learning on the fleet learner of {} needs a build with the `fleet` feature", fleet.id)
    }
}

/// A local reference policy, for measuring the raw baseline's match: the latent chunks of a few
/// scenes, each from the state the previous decoded chunk ends in.
fn reference_chunks(
    codec: &Arc<ActionCodec>,
    task: SynergyTaskKind,
    session: &SessionConfig,
    start: JointVector,
) -> anyhow::Result<Vec<(Vec<[f32; LATENT_DIM]>, JointVector)>> {
    let scenes = LatestSlot::default();
    let mut policy = SynergyTaskPolicy::new(
        codec.clone(),
        scenes.clone(),
        session.rl.rl_token_dim,
        &session.chunk,
        session.control.rate_hz,
    );
    let mut out = Vec::new();
    for e in 0..4 {
        scenes.put(SynergyScene::draw(task, MATCH_SCENE_SEED, e));
        let mut q = start;
        for _ in 0..EPISODE_FRAMES / session.chunk.executed {
            let obs = Observation { images: Vec::new(), state: q.as_slice().to_vec(), prompt: None, rtc: None };
            let z: Vec<[f32; LATENT_DIM]> = policy
                .infer(&obs)
                .map_err(|e| anyhow::anyhow!(e))?
                .actions
                .iter()
                .map(|r| std::array::from_fn(|i| r[i]))
                .collect();
            let frames = codec.decode(&z, &q).map_err(|e| anyhow::anyhow!(e))?;
            let next = frames[session.chunk.executed - 1];
            out.push((z, q));
            q = next;
        }
    }
    Ok(out)
}

/// The serving side of one seed: the latent residual, or the raw one with matched noise and bound.
fn serving_for(
    codec: &Arc<ActionCodec>,
    task: SynergyTaskKind,
    variant: ResidualVariant,
    session: &SessionConfig,
    seed: u64,
    start: JointVector,
) -> anyhow::Result<(ResidualServing, ResidualSpace, Option<RawMatch>)> {
    let (rl, chunk) = (&session.rl, &session.chunk);
    // Each hand is bounded by its own codec's b^z.
    let envelope_of = |side: Side| codec.card.hand(side).map(|h| h.latent_envelope.clone()).unwrap_or_default();
    let envelope = [envelope_of(Side::Left), envelope_of(Side::Right)];
    let latent = ResidualSpace::latent(rl, chunk);
    let noise = ExplorationNoise::from_config(rl);
    match variant {
        ResidualVariant::Latent => Ok((ResidualServing::new(latent.clone(), noise, envelope, seed), latent, None)),
        ResidualVariant::Raw => {
            let refs = reference_chunks(codec, task, session, start)?;
            let matched =
                match_raw_to_latent(codec.as_ref(), &latent, &noise, &refs, 8, &mut ChaCha8Rng::seed_from_u64(seed))
                    .map_err(|e| anyhow::anyhow!("matching the raw residual: {e}"))?;
            let raw = ResidualSpace::raw(rl, chunk, matched.bound_hand_rad as f32);
            let noise = ExplorationNoise { sigma_hand: matched.sigma_hand_rad, ..noise };
            Ok((ResidualServing::new(raw.clone(), noise, envelope, seed), raw, Some(matched)))
        }
    }
}

/// The sim robot's start posture (arms at rest, hands flat), where every episode begins.
fn rest_posture(rig: &LoadedRig) -> anyhow::Result<JointVector> {
    let limits = crate::retarget::Retargeter::from_rig(&rig.config, &rig.dir)?.joint_limits();
    Ok(crate::session::rig::start_posture(&rig.config, &limits))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::codec::Architecture;
    use crate::config::CodecConfig;

    #[test]
    fn each_hand_is_bounded_by_its_own_codec_envelope() {
        let arch =
            Architecture::from_config(&CodecConfig { d_model: 16, layers: 1, heads: 2, ..CodecConfig::default() }, 32);
        let mut codec = ActionCodec::untrained(arch, 1).unwrap();
        for hand in &mut codec.card.hands {
            hand.latent_envelope = vec![if hand.side == Side::Left { 0.5 } else { 2.0 }; 9];
        }
        let codec = Arc::new(codec);
        let session = SessionConfig::default();
        let start = JointVector::zeros();
        let (serving, _, _) =
            serving_for(&codec, SynergyTaskKind::Rotate, ResidualVariant::Latent, &session, 0, start).unwrap();
        assert_eq!(serving.envelopes()[Side::Left.index()], vec![0.5; 9]);
        assert_eq!(serving.envelopes()[Side::Right.index()], vec![2.0; 9]);
    }
}
