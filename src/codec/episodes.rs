//! Where codec training data comes from: a folder of episode files (documented in
//! devices/PROTOCOLS.md), dexloop recordings, or the simulated operator.
//!
//! Episode file (`*.json`): `{"name": str?, "rate_hz": 30.0?, "commands": [[54 floats], ..],
//! "states": [[54 floats], ..]?}`, one row per control frame, joint order of [`crate::layout`],
//! radians. `commands` are the live operator commands; `states`, if present, the measured state.

use super::CodecError;
use super::data::Episode;
use super::init::Init;
use crate::config::SimOperatorConfig;
use crate::layout::{ARM_DOF, Block, HAND_DOF, JointVector, Side, wuji_hand_limits};
use crate::sim::operator::{HandIntent, SimOperator, synergy_posture};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The on-disk episode file.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct EpisodeFile {
    #[serde(default)]
    pub name: Option<String>,
    /// Control rate of the rows (Hz); the codec expects the rig's rate.
    #[serde(default)]
    pub rate_hz: Option<f64>,
    pub commands: Vec<JointVector>,
    #[serde(default)]
    pub states: Option<Vec<JointVector>>,
}

/// Read one episode file.
pub(crate) fn load_episode_file(path: &Path) -> Result<Episode, CodecError> {
    let text = std::fs::read_to_string(path).map_err(|source| CodecError::Read { file: path.into(), source })?;
    let file: EpisodeFile =
        serde_json::from_str(&text).map_err(|e| CodecError::bad_file(path, format!("not an episode file: {e}")))?;
    if let Some(states) = &file.states
        && states.len() != file.commands.len()
    {
        return Err(CodecError::bad_file(
            path,
            format!("{} states for {} commands", states.len(), file.commands.len()),
        ));
    }
    let rows = file.commands.iter().chain(file.states.iter().flatten());
    if let Some(k) = rows.clone().position(|q| !q.is_finite()) {
        return Err(CodecError::bad_file(path, format!("row {k} has a non-finite value")));
    }
    let name = file.name.unwrap_or_else(|| {
        path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "episode".into())
    });
    Ok(Episode { name, commands: file.commands, states: file.states })
}

/// Write one episode file (pretty enough to diff, compact enough to store).
#[cfg(test)]
pub(crate) fn save_episode_file(path: &Path, episode: &Episode, rate_hz: f64) -> Result<(), CodecError> {
    let file = EpisodeFile {
        name: Some(episode.name.clone()),
        rate_hz: Some(rate_hz),
        commands: episode.commands.clone(),
        states: episode.states.clone(),
    };
    let text = serde_json::to_string(&file).map_err(|e| CodecError::Data(e.to_string()))?;
    std::fs::write(path, text).map_err(|source| CodecError::Write { file: path.into(), source })
}

/// Every `*.json` episode file in `dir` and its immediate subfolders (one per session), sorted by
/// path so the data (and its hash) never depends on directory order.
pub fn load_episode_folder(dir: &Path) -> Result<Vec<Episode>, CodecError> {
    let mut files = Vec::new();
    collect_ext(dir, "json", &mut files, 1)?;
    files.sort();
    files.iter().map(|f| load_episode_file(f)).collect()
}

/// Episodes from a dexloop recordings folder: every `.mcap` in it and in its session subfolders
/// (sorted by path), cut into the runs of frames where the operator drove the robot with live
/// gloves (the live operator command, never the blended one), plus any episode files (`*.json`).
pub fn load_episodes_from_recordings(dir: &Path) -> Result<Vec<Episode>, CodecError> {
    let mut files = Vec::new();
    collect_ext(dir, "mcap", &mut files, 1)?;
    files.sort();
    let mut episodes = Vec::new();
    for file in &files {
        let frames = crate::record::read_frames(file).map_err(|e| CodecError::Data(e.to_string()))?;
        let mut run: Vec<&crate::record::RecordedFrame> = Vec::new();
        let flush = |run: &mut Vec<&crate::record::RecordedFrame>, episodes: &mut Vec<Episode>| {
            if !run.is_empty() {
                episodes.push(Episode {
                    name: format!("{}@{}", file.display(), run[0].tick),
                    commands: run.iter().map(|f| f.operator).collect(),
                    states: Some(
                        run.iter().map(|f| f.measured.as_ref().map(|m| m.value).unwrap_or(f.executed)).collect(),
                    ),
                });
            }
            run.clear();
        };
        for f in &frames {
            if operator_drove(f) {
                run.push(f);
            } else {
                flush(&mut run, &mut episodes);
            }
        }
        flush(&mut run, &mut episodes);
    }
    episodes.extend(load_episode_folder(dir)?);
    if episodes.is_empty() {
        return Err(CodecError::Data(format!("{}: no recordings (*.mcap) or episode files (*.json)", dir.display())));
    }
    Ok(episodes)
}

/// Both gloves live and the operator in control: real human hand motion, the frames whose live
/// operator command supervises the codec and the policy.
pub(crate) fn operator_drove(f: &crate::record::RecordedFrame) -> bool {
    f.intervention && f.operator_live[1] && f.operator_live[3]
}

pub(crate) fn collect_ext(dir: &Path, ext: &str, out: &mut Vec<PathBuf>, depth: usize) -> Result<(), CodecError> {
    let entries = std::fs::read_dir(dir).map_err(|source| CodecError::Read { file: dir.into(), source })?;
    for entry in entries {
        let path = entry.map_err(|source| CodecError::Read { file: dir.into(), source })?.path();
        if path.is_dir() && depth > 0 {
            collect_ext(&path, ext, out, depth - 1)?;
        } else if path.extension().is_some_and(|e| e == ext) && !path.ends_with("session.json") {
            // A session's index sits beside its recordings; it is not an episode.
            out.push(path);
        }
    }
    Ok(())
}

/// How to synthesize training data from the simulated operator.
#[derive(Clone, Debug, PartialEq)]
pub struct SimDataOptions {
    pub episodes: usize,
    pub seconds: f64,
    pub rate_hz: f64,
    pub seed: u64,
}

impl Default for SimDataOptions {
    fn default() -> Self {
        SimDataOptions { episodes: 200, seconds: 30.0, rate_hz: 30.0, seed: 0 }
    }
}

/// Episodes of the simulated operator's hands at the control rate: free motion through the
/// synergies (with tremor), interleaved with reaches to random postures off the synergy plane
/// (what a real operator does when shaping a grasp), then easing back. The reaches give every
/// joint its own motion, so a frame has more than nine independent directions.
pub fn sim_episodes(options: &SimDataOptions) -> Vec<Episode> {
    (0..options.episodes).map(|e| sim_episode(options, e as u64)).collect()
}

/// The training data a command names: `sim` for simulated operator episodes, else a folder of
/// recordings or episode files.
pub(crate) fn training_episodes(data: &str, sim: &SimDataOptions) -> Result<Vec<Episode>, CodecError> {
    if data == "sim" { Ok(sim_episodes(sim)) } else { load_episodes_from_recordings(Path::new(data)) }
}

fn sim_episode(options: &SimDataOptions, index: u64) -> Episode {
    let seed = options.seed.wrapping_mul(1_000_003).wrapping_add(index);
    let mut op = SimOperator::new(SimOperatorConfig::default(), seed, 90.0, 120.0);
    let mut rng = Init::new(seed ^ 0x5eed_c0de);
    let frames = (options.seconds * options.rate_hz).round() as usize;
    let period_ns = (1e9 / options.rate_hz).round() as u64;
    let limits = wuji_hand_limits();
    // Per hand: the time of its next intent change, and whether it is reaching.
    let mut next_ns = [0u64; 2];
    let mut reaching = [false; 2];
    let mut commands = Vec::with_capacity(frames);
    for k in 0..frames {
        let now = k as u64 * period_ns;
        for side in Side::BOTH {
            let i = side.index();
            if now < next_ns[i] {
                continue;
            }
            if reaching[i] {
                op.release_to_free(side, now);
                next_ns[i] = now + secs(rng.range(1.0, 3.0));
                reaching[i] = false;
            } else {
                let from = op.hand_joints(side, now);
                let mut target = synergy_posture(rng.range(0.0, 1.0), rng.range(-1.0, 1.0), rng.range(0.0, 1.0));
                let offsets = rng.normal(HAND_DOF);
                for j in 0..HAND_DOF {
                    target[j] = (target[j] + 0.25 * f64::from(offsets[j])).clamp(limits[j].0, limits[j].1);
                }
                let speed = rng.range(0.6, 1.8);
                let dist = (0..HAND_DOF).map(|j| (target[j] - from[j]).abs()).fold(0.0, f64::max);
                op.set_intent(side, HandIntent::Match { target, from, start_ns: now, speed_rad_per_s: speed });
                next_ns[i] = now + secs(dist / speed + rng.range(0.2, 1.0));
                reaching[i] = true;
            }
        }
        let mut q = JointVector::zeros();
        let t = k as f64 / options.rate_hz;
        for side in Side::BOTH {
            q.set_block(Block::hand(side), &op.hand_joints(side, now));
            // Arms only need to be plausible: the codec passes them through.
            let arm = q.block_mut(Block::arm(side));
            for (j, v) in arm.iter_mut().enumerate().take(ARM_DOF) {
                *v = 0.2 * (0.3 * t + j as f64 + seed as f64).sin();
            }
        }
        commands.push(q);
    }
    Episode { name: format!("sim-{seed:06}"), commands, states: None }
}

fn secs(s: f64) -> u64 {
    (s.max(0.0) * 1e9) as u64
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn sim_episodes_are_seeded_and_inside_limits() {
        let opts = SimDataOptions { episodes: 2, seconds: 4.0, ..Default::default() };
        let a = sim_episodes(&opts);
        assert_eq!(a, sim_episodes(&opts));
        assert_eq!(a[0].len(), 120);
        let limits = wuji_hand_limits();
        for q in &a[0].commands {
            for (j, v) in q.block(Block::HandLeft).iter().enumerate() {
                assert!(*v >= limits[j].0 - 1e-9 && *v <= limits[j].1 + 1e-9);
            }
        }
        assert_ne!(a[0].commands[60], a[1].commands[60]);
    }

    #[test]
    fn episode_files_round_trip_and_reject_garbage() {
        let dir = tempfile::tempdir().unwrap();
        let ep = sim_episodes(&SimDataOptions { episodes: 1, seconds: 2.0, ..Default::default() }).remove(0);
        save_episode_file(&dir.path().join("a.json"), &ep, 30.0).unwrap();
        let back = load_episodes_from_recordings(dir.path()).unwrap();
        assert_eq!(back.len(), 1);
        assert_eq!(back[0].commands.len(), ep.commands.len());
        assert!(back[0].commands[5].max_abs_diff(&ep.commands[5]) < 1e-12);
        std::fs::write(dir.path().join("b.json"), "{\"commands\": [[1.0]]}").unwrap();
        let err = load_episode_folder(dir.path()).unwrap_err().to_string();
        assert!(err.contains("b.json") && err.contains("expected 54"), "{err}");
        let empty = tempfile::tempdir().unwrap();
        assert!(
            load_episodes_from_recordings(empty.path())
                .unwrap_err()
                .to_string()
                .contains("no recordings (*.mcap) or episode files")
        );
    }
}
