//! The control loop's side of live logging: a [`TickObserver`] that snapshots the tick and hands
//! it to the `rerun` thread without waiting (on the real clock a full queue drops and counts).

use super::logger::VizSender;
use super::message::{TickSnapshot, VizImage, VizMessage};
use crate::record::messages::LogMsg;
use crate::session::observer::{TickObserver, TickReport};

pub(crate) struct VizObserver {
    sender: VizSender,
}

impl VizObserver {
    pub fn new(sender: VizSender) -> Self {
        VizObserver { sender }
    }
}

impl TickObserver for VizObserver {
    fn observe(&mut self, report: &TickReport) {
        let Some(frame) = &report.output.frame else { return };
        let snapshot = TickSnapshot {
            frame: frame.clone(),
            logs: report.output.events.iter().map(LogMsg::from_event).collect(),
            images: report
                .new_images
                .iter()
                .map(|(name, img)| (name.clone(), VizImage::Raw(img.value.clone())))
                .collect(),
            trackers: report.new_trackers.iter().map(|(side, pose)| (*side, pose.value)).collect(),
            latency: Some(report.output.latency),
        };
        self.sender.send(VizMessage::Tick(Box::new(snapshot)));
    }
}
