//! The way back from the station to a UDP glove bridge: the address its authentic datagrams come
//! from, what it reports of its gloves, and the request that it run a glove's own calibration flow
//! (devices/PROTOCOLS.md, "Device reports").

use super::device_report::{CalibrateRequest, CalibrationProgress, ReportedDevice};
use super::link_auth::{Sealer, seal_if};
use super::stats::StatsHandle;
use crate::layout::Side;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex};

/// The way back to a glove bridge: the address its authentic datagrams come from, its device
/// reports, and the request that it run a glove's own calibration flow.
#[derive(Clone)]
pub struct GloveLink {
    socket: Arc<UdpSocket>,
    peer: Arc<Mutex<Option<SocketAddr>>>,
    sealer: Option<Arc<Mutex<Sealer>>>,
    next_id: Arc<AtomicU32>,
    pub stats: StatsHandle,
}

impl GloveLink {
    pub(crate) fn new(
        socket: UdpSocket,
        peer: Arc<Mutex<Option<SocketAddr>>>,
        sealer: Option<Sealer>,
        stats: StatsHandle,
    ) -> GloveLink {
        GloveLink {
            socket: Arc::new(socket),
            peer,
            sealer: sealer.map(|s| Arc::new(Mutex::new(s))),
            next_id: Arc::new(AtomicU32::new(1)),
            stats,
        }
    }

    /// Where the bridge's datagrams come from (None until one arrived).
    pub fn peer(&self) -> Option<SocketAddr> {
        *self.peer.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Ask the bridge to run `side`'s calibration flow; the request's id, to follow its progress.
    pub fn request_calibration(&self, side: Side) -> Result<u32, String> {
        let peer = self.peer().ok_or("no glove bridge heard on this link yet (is it running and sending?)")?;
        let request_id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let bytes = CalibrateRequest { side, request_id }.encode();
        let bytes = match &self.sealer {
            Some(s) => seal_if(Some(&mut s.lock().unwrap_or_else(|p| p.into_inner())), bytes),
            None => bytes,
        };
        self.socket.send_to(&bytes, peer).map_err(|e| format!("sending the calibration request to {peer}: {e}"))?;
        Ok(request_id)
    }

    /// What the bridge last reported of `side`'s glove.
    pub fn reported(&self, side: Side) -> Option<ReportedDevice> {
        self.stats.snapshot().reported.into_iter().find(|r| r.side.as_deref() == Some(side.name()))
    }

    /// The progress the bridge reported for request `request_id` of `side`.
    pub fn calibration(&self, side: Side, request_id: u32) -> Option<CalibrationProgress> {
        self.reported(side)?.calibration.filter(|c| c.request_id == request_id)
    }
}
