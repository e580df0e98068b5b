//! Camera videos through the `ffmpeg` command: the recorded JPEG frames are piped in as they are
//! (ffmpeg decodes them) and come out as H.264 in yuv420p, which LeRobot 0.4.x decodes with
//! torchcodec or pyav. A keyframe every 2 frames, as LeRobot's own encoder, so random access is
//! cheap during training.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};

/// The codec name written to `info.json` (`video.codec`).
pub(crate) const VIDEO_CODEC: &str = "h264";
pub(crate) const PIX_FMT: &str = "yuv420p";

/// Whether an `ffmpeg` with libx264 can be run.
pub fn ffmpeg_available() -> bool {
    Command::new("ffmpeg")
        .args(["-hide_banner", "-loglevel", "error", "-h", "encoder=libx264"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .output()
        .is_ok_and(|o| o.status.success() && String::from_utf8_lossy(&o.stdout).contains("libx264"))
}

/// One mp4 being written by an ffmpeg child process.
pub(crate) struct VideoEncoder {
    path: PathBuf,
    child: Child,
    stdin: Option<ChildStdin>,
    frames: u64,
}

impl VideoEncoder {
    pub fn start(path: &Path, fps: u32) -> anyhow::Result<Self> {
        let fps = fps.to_string();
        let mut child = Command::new("ffmpeg")
            .args(["-hide_banner", "-loglevel", "error", "-nostdin", "-y"])
            .args(["-f", "image2pipe", "-c:v", "mjpeg", "-framerate", &fps, "-i", "-"])
            .args(["-c:v", "libx264", "-preset", "veryfast", "-crf", "23", "-g", "2", "-pix_fmt", PIX_FMT])
            .args(["-r", &fps, "-an", "-movflags", "+faststart", "-f", "mp4"])
            .arg(path)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| anyhow::anyhow!("starting ffmpeg for {}: {e}", path.display()))?;
        let stdin = child.stdin.take();
        Ok(VideoEncoder { path: path.to_path_buf(), child, stdin, frames: 0 })
    }

    /// Append one frame (a complete JPEG image).
    pub(crate) fn push_jpeg(&mut self, jpeg: &[u8]) -> anyhow::Result<()> {
        let Some(stdin) = self.stdin.as_mut() else {
            anyhow::bail!("{}: encoder already finished", self.path.display());
        };
        if let Err(e) = stdin.write_all(jpeg) {
            // ffmpeg closed its input: its own message says why.
            self.stdin = None;
            let out = self.child.stderr_text();
            anyhow::bail!("ffmpeg stopped while writing {} ({e}): {out}", self.path.display());
        }
        self.frames += 1;
        Ok(())
    }

    /// Close the input and wait for the file; returns the frame count.
    pub fn finish(mut self) -> anyhow::Result<u64> {
        drop(self.stdin.take());
        let status = self.child.wait().map_err(|e| anyhow::anyhow!("waiting for ffmpeg: {e}"))?;
        if !status.success() {
            let out = self.child.stderr_text();
            anyhow::bail!("ffmpeg failed writing {} ({status}): {out}", self.path.display());
        }
        Ok(self.frames)
    }
}

trait StderrText {
    fn stderr_text(&mut self) -> String;
}

impl StderrText for Child {
    /// What the child wrote to stderr (after it exited), trimmed.
    fn stderr_text(&mut self) -> String {
        let _ = self.wait();
        let mut text = String::new();
        if let Some(mut err) = self.stderr.take() {
            let _ = std::io::Read::read_to_string(&mut err, &mut text);
        }
        text.trim().to_string()
    }
}

impl Drop for VideoEncoder {
    fn drop(&mut self) {
        // An abandoned export must not leave ffmpeg running.
        if self.stdin.is_some() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
