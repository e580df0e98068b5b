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

/// The end of ffmpeg's stderr kept for error messages.
const STDERR_TAIL_BYTES: usize = 16 << 10;

/// One mp4 being written by an ffmpeg child process.
pub(crate) struct VideoEncoder {
    path: PathBuf,
    child: Child,
    stdin: Option<ChildStdin>,
    /// Drains stderr as it comes: a child that fills its stderr pipe while we fill its stdin would
    /// otherwise wait on us as we wait on it. Yields the tail.
    stderr: Option<std::thread::JoinHandle<Vec<u8>>>,
    frames: u64,
}

impl VideoEncoder {
    pub fn start(path: &Path, fps: u32) -> anyhow::Result<Self> {
        let fps = fps.to_string();
        let mut command = Command::new("ffmpeg");
        command
            .args(["-hide_banner", "-loglevel", "error", "-nostdin", "-y"])
            .args(["-f", "image2pipe", "-c:v", "mjpeg", "-framerate", &fps, "-i", "-"])
            .args(["-c:v", "libx264", "-preset", "veryfast", "-crf", "23", "-g", "2", "-pix_fmt", PIX_FMT])
            .args(["-r", &fps, "-an", "-movflags", "+faststart", "-f", "mp4"])
            .arg(path);
        Self::spawn(command, path)
    }

    fn spawn(mut command: Command, path: &Path) -> anyhow::Result<Self> {
        let mut child = command
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| anyhow::anyhow!("starting ffmpeg for {}: {e}", path.display()))?;
        let stdin = child.stdin.take();
        let stderr = child
            .stderr
            .take()
            .map(|mut err| {
                std::thread::Builder::new().name("ffmpeg-stderr".into()).spawn(move || {
                    let mut tail = Vec::new();
                    let mut chunk = [0u8; 4096];
                    while let Ok(n @ 1..) = std::io::Read::read(&mut err, &mut chunk) {
                        tail.extend_from_slice(&chunk[..n]);
                        if tail.len() > 2 * STDERR_TAIL_BYTES {
                            tail.drain(..tail.len() - STDERR_TAIL_BYTES);
                        }
                    }
                    tail
                })
            })
            .transpose()
            .map_err(|e| anyhow::anyhow!("starting the stderr reader for ffmpeg: {e}"))?;
        Ok(VideoEncoder { path: path.to_path_buf(), child, stdin, stderr, frames: 0 })
    }

    /// Append one frame (a complete JPEG image).
    pub(crate) fn push_jpeg(&mut self, jpeg: &[u8]) -> anyhow::Result<()> {
        let Some(stdin) = self.stdin.as_mut() else {
            anyhow::bail!("{}: encoder already finished", self.path.display());
        };
        if let Err(e) = stdin.write_all(jpeg) {
            // ffmpeg closed its input: its own message says why.
            self.stdin = None;
            let out = self.stderr_text();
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
            let out = self.stderr_text();
            anyhow::bail!("ffmpeg failed writing {} ({status}): {out}", self.path.display());
        }
        Ok(self.frames)
    }
}

impl VideoEncoder {
    /// The tail of what the child wrote to stderr (after it exited), trimmed.
    fn stderr_text(&mut self) -> String {
        let _ = self.child.wait();
        let tail = self.stderr.take().and_then(|t| t.join().ok()).unwrap_or_default();
        let start = tail.len().saturating_sub(STDERR_TAIL_BYTES);
        String::from_utf8_lossy(&tail[start..]).trim().to_string()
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_child_that_floods_stderr_before_reading_stdin_does_not_deadlock_the_export() {
        // 4 MB to stderr before it reads a byte of stdin, then 1 MB of stdin: each pipe holds 64 KB.
        let mut flood = Command::new("sh");
        flood.args(["-c", "head -c 4000000 /dev/zero | tr '\\0' x >&2; cat > /dev/null"]);
        let dir = tempfile::tempdir().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        let path = dir.path().join("x.mp4");
        std::thread::spawn(move || {
            let result = (|| {
                let mut encoder = VideoEncoder::spawn(flood, &path)?;
                for _ in 0..256 {
                    encoder.push_jpeg(&[0u8; 4096])?;
                }
                encoder.finish()
            })();
            let _ = tx.send(result.map_err(|e| e.to_string()));
        });
        let frames = rx.recv_timeout(std::time::Duration::from_secs(60)).expect("the export deadlocked");
        assert_eq!(frames, Ok(256));
    }
}
