//! USB (UVC) cameras through V4L2 memory-mapped streaming, one named thread per camera.
//!
//! The camera is opened by its stable id (`/dev/v4l/by-id/...`), asked for MJPEG or YUYV at the
//! configured capture size and rate, and each dequeued frame is decoded, center-cropped and
//! resized to the policy size, stamped with its capture time and put in a latest-value slot. A
//! stream that delivers nothing for `stall_timeout_s` is reported as stalled and re-opened, and a
//! camera that is unplugged or absent at start is retried, so a camera fault is a status line,
//! never a stop of the station.

use super::frame_convert::{PixelLayout, frame_to_image};
use super::stats::StatsHandle;
use super::thread::{DriverError, DriverThread, REOPEN_PERIOD, sleep_unless_stopped};
use super::v4l2_sys as sys;
use crate::clock::Clock;
use crate::config::V4l2CameraConfig;
use crate::devices::slot::LatestSlot;
use crate::devices::{Camera, Image, Stamped};
use std::os::fd::{AsRawFd, OwnedFd};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Buffers queued in the driver: enough to ride out a late dequeue, few enough to stay fresh.
const BUFFER_COUNT: u32 = 4;
/// How long one wait for a frame may take, so `stop` is seen promptly.
const POLL_TIMEOUT_MS: i32 = 100;
/// Buffer timestamps use CLOCK_MONOTONIC (`V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC`).
const BUF_FLAG_TIMESTAMP_MONOTONIC: u32 = 0x2000;

/// Where a stable camera id points: an absolute path, or a name inside `/dev/v4l/by-id/`.
pub(crate) fn device_path(id: &str) -> PathBuf {
    if id.starts_with('/') { PathBuf::from(id) } else { PathBuf::from("/dev/v4l/by-id").join(id) }
}

/// A V4L2 camera as the station sees it.
pub(crate) struct V4l2Camera {
    name: String,
    slot: LatestSlot<Stamped<Image>>,
    pub driver: DriverThread,
}

impl Camera for V4l2Camera {
    fn name(&self) -> &str {
        &self.name
    }

    fn latest(&mut self, _now_ns: u64) -> Option<Stamped<Image>> {
        self.slot.get()
    }
}

/// What the capture thread needs to know about one camera.
#[derive(Clone, Debug)]
pub(crate) struct CaptureSpec {
    pub name: String,
    pub config: V4l2CameraConfig,
    pub out_width: u32,
    pub out_height: u32,
    pub rate_hz: f64,
}

/// Start capturing `spec`; the thread keeps trying until the camera is there.
pub(crate) fn spawn_v4l2_camera(spec: CaptureSpec, clock: Arc<dyn Clock>) -> Result<V4l2Camera, DriverError> {
    let slot = LatestSlot::default();
    let name = spec.name.clone();
    let s = slot.clone();
    let driver = DriverThread::spawn(&format!("camera-v4l2-{name}"), move |stop, stats| {
        capture_loop(&spec, &s, clock.as_ref(), &stop, &stats)
    })?;
    Ok(V4l2Camera { name, slot, driver })
}

fn capture_loop(
    spec: &CaptureSpec,
    slot: &LatestSlot<Stamped<Image>>,
    clock: &dyn Clock,
    stop: &AtomicBool,
    stats: &StatsHandle,
) {
    let path = device_path(&spec.config.device);
    let mut opened_before = false;
    while !stop.load(Ordering::Relaxed) {
        match Stream::open(&path, spec) {
            Ok(mut stream) => {
                if opened_before {
                    stats.update(|s| s.reconnects += 1);
                }
                opened_before = true;
                stats.update(|s| {
                    s.connected = true;
                    s.last_error = None;
                });
                let reason = stream.run(spec, slot, clock, stop, stats);
                stats.update(|s| {
                    s.connected = false;
                    if reason.is_some() {
                        s.last_error = reason;
                    }
                });
            }
            Err(e) => stats.update(|s| {
                s.connected = false;
                s.last_error = Some(format!("opening {}: {e}", path.display()));
            }),
        }
        sleep_unless_stopped(stop, REOPEN_PERIOD);
    }
}

/// A streaming capture device with its mapped buffers; streaming stops on drop.
struct Stream {
    fd: OwnedFd,
    buffers: Vec<sys::MappedBuffer>,
    layout: PixelLayout,
    width: u32,
    height: u32,
}

impl Stream {
    fn open(path: &std::path::Path, spec: &CaptureSpec) -> std::io::Result<Stream> {
        use std::os::unix::fs::OpenOptionsExt;
        let file = std::fs::OpenOptions::new().read(true).write(true).custom_flags(libc::O_NONBLOCK).open(path)?;
        let fd = OwnedFd::from(file);
        let mut cap = sys::Capability::default();
        sys::ioctl(&fd, sys::VIDIOC_QUERYCAP, &mut cap, "VIDIOC_QUERYCAP (is this a V4L2 device?)")?;
        let caps = if cap.capabilities & sys::CAP_DEVICE_CAPS != 0 { cap.device_caps } else { cap.capabilities };
        if caps & sys::CAP_VIDEO_CAPTURE == 0 || caps & sys::CAP_STREAMING == 0 {
            return Err(invalid(format!("{} cannot stream video capture (a metadata node?)", path.display())));
        }
        let wanted = match spec.config.format {
            crate::config::V4l2PixelFormat::Mjpeg => sys::PIX_FMT_MJPEG,
            crate::config::V4l2PixelFormat::Yuyv => sys::PIX_FMT_YUYV,
        };
        let pix = sys::PixFormat {
            width: spec.config.capture_width,
            height: spec.config.capture_height,
            pixelformat: wanted,
            field: sys::FIELD_NONE,
            ..Default::default()
        };
        let mut format = sys::Format::capture(pix);
        sys::ioctl(&fd, sys::VIDIOC_S_FMT, &mut format, "VIDIOC_S_FMT")?;
        let got = format.pix;
        let layout = match got.pixelformat {
            sys::PIX_FMT_MJPEG => PixelLayout::Mjpeg,
            sys::PIX_FMT_YUYV => PixelLayout::Yuyv,
            other => {
                return Err(invalid(format!(
                    "camera offers {} instead of {}; only MJPG and YUYV are read",
                    sys::fourcc_name(other),
                    sys::fourcc_name(wanted)
                )));
            }
        };
        // The frame rate is a request; a camera that cannot set it keeps its own.
        let interval = sys::Fract { numerator: 1000, denominator: (spec.rate_hz * 1000.0).round() as u32 };
        let mut parm = sys::StreamParm::capture(sys::CaptureParm { timeperframe: interval, ..Default::default() });
        if let Err(e) = sys::ioctl(&fd, sys::VIDIOC_S_PARM, &mut parm, "VIDIOC_S_PARM") {
            tracing::warn!("camera {}: frame rate not set: {e}", spec.name);
        }
        let mut req = sys::RequestBuffers {
            count: BUFFER_COUNT,
            type_: sys::BUF_TYPE_VIDEO_CAPTURE,
            memory: sys::MEMORY_MMAP,
            ..Default::default()
        };
        sys::ioctl(&fd, sys::VIDIOC_REQBUFS, &mut req, "VIDIOC_REQBUFS")?;
        if req.count == 0 {
            return Err(invalid("the driver granted no capture buffers".into()));
        }
        let mut buffers = Vec::new();
        for index in 0..req.count {
            let mut buf = sys::Buffer::mmap_capture(index);
            sys::ioctl(&fd, sys::VIDIOC_QUERYBUF, &mut buf, "VIDIOC_QUERYBUF")?;
            buffers.push(sys::MappedBuffer::map(&fd, buf.offset(), buf.length as usize)?);
            sys::ioctl(&fd, sys::VIDIOC_QBUF, &mut buf, "VIDIOC_QBUF")?;
        }
        let mut kind = sys::BUF_TYPE_VIDEO_CAPTURE as libc::c_int;
        sys::ioctl(&fd, sys::VIDIOC_STREAMON, &mut kind, "VIDIOC_STREAMON")?;
        Ok(Stream { fd, buffers, layout, width: got.width, height: got.height })
    }

    /// Dequeue frames until stopped; returns why the stream ended (None when stopped).
    fn run(
        &mut self,
        spec: &CaptureSpec,
        slot: &LatestSlot<Stamped<Image>>,
        clock: &dyn Clock,
        stop: &AtomicBool,
        stats: &StatsHandle,
    ) -> Option<String> {
        let stall_ns = crate::clock::secs_to_ns(spec.config.stall_timeout_s);
        let mut last_frame_ns = clock.now_ns();
        let mut last_sequence: Option<u32> = None;
        while !stop.load(Ordering::Relaxed) {
            let mut pfd = libc::pollfd { fd: self.fd.as_raw_fd(), events: libc::POLLIN, revents: 0 };
            // SAFETY: one valid pollfd for the duration of the call.
            let ready = unsafe { libc::poll(&mut pfd, 1, POLL_TIMEOUT_MS) };
            let now_ns = clock.now_ns();
            if ready <= 0 || pfd.revents & libc::POLLIN == 0 {
                if pfd.revents & (libc::POLLERR | libc::POLLHUP) != 0 {
                    return Some("device went away (unplugged?)".into());
                }
                if now_ns.saturating_sub(last_frame_ns) > stall_ns {
                    stats.update(|s| s.watchdog_trips += 1);
                    return Some(format!("stalled: no frame for {:.2} s, re-opening", spec.config.stall_timeout_s));
                }
                continue;
            }
            let mut buf = sys::Buffer::mmap_capture(0);
            if let Err(e) = sys::ioctl(&self.fd, sys::VIDIOC_DQBUF, &mut buf, "VIDIOC_DQBUF") {
                if e.kind() == std::io::ErrorKind::WouldBlock {
                    continue;
                }
                return Some(e.to_string());
            }
            last_frame_ns = now_ns;
            if let Some(prev) = last_sequence {
                let step = buf.sequence.wrapping_sub(prev);
                if step > 1 {
                    stats.update(|s| {
                        s.gaps += 1;
                        s.lost += u64::from(step - 1);
                    });
                }
            }
            last_sequence = Some(buf.sequence);
            let capture_ns = capture_time(&buf, now_ns);
            let data = self.buffers.get(buf.index as usize).map(|b| b.bytes(buf.bytesused as usize));
            match data.map(|d| frame_to_image(self.layout, d, self.width, self.height, spec.out_width, spec.out_height))
            {
                Some(Ok(image)) => {
                    slot.put(Stamped::new(capture_ns, image));
                    stats.sample(now_ns);
                }
                Some(Err(e)) => stats.update(|s| {
                    s.malformed += 1;
                    s.last_error = Some(e.to_string());
                }),
                None => return Some(format!("driver returned buffer {} of {}", buf.index, self.buffers.len())),
            }
            if let Err(e) = sys::ioctl(&self.fd, sys::VIDIOC_QBUF, &mut buf, "VIDIOC_QBUF") {
                return Some(e.to_string());
            }
        }
        None
    }
}

impl Drop for Stream {
    fn drop(&mut self) {
        let mut kind = sys::BUF_TYPE_VIDEO_CAPTURE as libc::c_int;
        // Best effort: an unplugged device refuses, and closing the fd stops it anyway.
        let _ = sys::ioctl(&self.fd, sys::VIDIOC_STREAMOFF, &mut kind, "VIDIOC_STREAMOFF");
        self.buffers.clear();
    }
}

/// The station time at which the frame was captured: the dequeue time minus the frame's age on
/// the monotonic clock (the driver stamps the start of exposure or of transfer). Without a
/// monotonic stamp, or with an implausible one, the dequeue time.
fn capture_time(buf: &sys::Buffer, dequeued_ns: u64) -> u64 {
    if buf.flags & BUF_FLAG_TIMESTAMP_MONOTONIC == 0 {
        return dequeued_ns;
    }
    let mut now = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: writes one timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut now) };
    let now_ns = now.tv_sec as i128 * 1_000_000_000 + now.tv_nsec as i128;
    let stamp_ns = buf.timestamp.tv_sec as i128 * 1_000_000_000 + buf.timestamp.tv_usec as i128 * 1000;
    let age_ns = now_ns - stamp_ns;
    if (0..1_000_000_000).contains(&age_ns) { dequeued_ns.saturating_sub(age_ns as u64) } else { dequeued_ns }
}

fn invalid(message: String) -> std::io::Error {
    std::io::Error::new(std::io::ErrorKind::InvalidInput, message)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::RealClock;
    use std::time::Duration;

    fn spec(device: &str) -> CaptureSpec {
        CaptureSpec {
            name: "head".into(),
            config: V4l2CameraConfig {
                device: device.into(),
                capture_width: 640,
                capture_height: 480,
                format: crate::config::V4l2PixelFormat::Mjpeg,
                stall_timeout_s: 0.5,
                required: true,
            },
            out_width: 224,
            out_height: 224,
            rate_hz: 30.0,
        }
    }

    #[test]
    fn stable_ids_resolve_under_by_id() {
        assert_eq!(device_path("usb-Cam_123-video-index0"), PathBuf::from("/dev/v4l/by-id/usb-Cam_123-video-index0"));
        assert_eq!(device_path("/dev/v4l/by-path/pci-0:1"), PathBuf::from("/dev/v4l/by-path/pci-0:1"));
    }

    /// No camera here (no /dev/video*, no v4l2loopback in a container): the driver must report
    /// the absent device and a file that is not a camera by name, keep retrying, and never panic.
    #[test]
    fn absent_and_non_camera_devices_are_reported_and_retried() {
        let clock: Arc<dyn Clock> = Arc::new(RealClock::default());
        let absent = spawn_v4l2_camera(spec("usb-absent-camera-video-index0"), clock.clone()).unwrap();
        let not_camera = spawn_v4l2_camera(spec("/dev/null"), clock).unwrap();
        std::thread::sleep(Duration::from_millis(1200));
        let a = absent.driver.stats.snapshot();
        assert!(!a.connected && a.samples == 0);
        let err = a.last_error.unwrap_or_default();
        assert!(err.contains("/dev/v4l/by-id/usb-absent-camera-video-index0") && err.contains("No such file"), "{err}");
        let n = not_camera.driver.stats.snapshot();
        let err = n.last_error.unwrap_or_default();
        assert!(err.contains("VIDIOC_QUERYCAP (is this a V4L2 device?)"), "{err}");
        let mut cam = absent;
        assert!(cam.latest(0).is_none());
    }
}
