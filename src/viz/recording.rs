//! `dexloop replay <episode.mcap> --rerun ...`: a recorded episode shown the way the live loop
//! shows it. Each recorded control frame becomes one tick snapshot with the camera frames, tracker
//! poses and `/events` entries that arrived since the previous frame.

use super::logger::VizSender;
use super::message::{TickSnapshot, VizImage, VizMessage};
use crate::layout::Side;
use crate::record::cameras::read_cameras;
use crate::record::inputs::read_inputs;
use crate::record::messages::LogMsg;
use crate::record::reader::{decode_json, for_each_message};
use crate::record::schema::TOPIC_EVENTS;
use std::path::Path;

/// Send every frame of the episode file to the logger; returns the frame count.
pub fn send_recording(path: &Path, sender: &VizSender) -> anyhow::Result<u64> {
    let inputs = read_inputs(path)?;
    let cameras = read_cameras(path)?;
    let mut logs: Vec<LogMsg> = Vec::new();
    for_each_message(path, |msg| {
        if msg.topic == TOPIC_EVENTS {
            logs.push(decode_json(path, &msg)?);
        }
        Ok(())
    })?;
    logs.sort_by_key(|l| l.timestamp.to_ns());
    let mut previous: Option<u64> = None;
    for f in &inputs.frames {
        let t = f.time_ns;
        let in_window = |ns: u64| previous.is_none_or(|p| ns > p) && ns <= t;
        let images = cameras
            .iter()
            .flat_map(|(name, track)| {
                track.between(previous, t).map(move |i| (name.clone(), VizImage::Jpeg(track.jpeg[i].clone())))
            })
            .collect();
        let trackers = Side::BOTH
            .iter()
            .filter_map(|side| {
                let latest = inputs.trackers[side.index()].iter().rev().find(|s| in_window(s.capture_ns))?;
                Some((*side, latest.value))
            })
            .collect();
        let snapshot = TickSnapshot {
            frame: f.to_frame(),
            logs: logs.iter().filter(|l| in_window(l.timestamp.to_ns())).cloned().collect(),
            images,
            trackers,
            latency: None,
        };
        sender.send(VizMessage::Tick(Box::new(snapshot)));
        previous = Some(t);
    }
    Ok(inputs.frames.len() as u64)
}
