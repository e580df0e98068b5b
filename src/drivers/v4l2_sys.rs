//! The slice of the Linux V4L2 ABI a capture camera needs (`linux/videodev2.h`, x86_64/aarch64
//! layouts): query, format, frame rate, memory-mapped buffers, stream on/off. Written against
//! the kernel header rather than pulled in through bindgen, so the build needs no libclang.

use std::io;
use std::os::fd::{AsRawFd, OwnedFd};

pub(crate) const BUF_TYPE_VIDEO_CAPTURE: u32 = 1;
pub(crate) const MEMORY_MMAP: u32 = 1;
pub(crate) const FIELD_NONE: u32 = 1;
pub(crate) const CAP_VIDEO_CAPTURE: u32 = 0x0000_0001;
pub(crate) const CAP_STREAMING: u32 = 0x0400_0000;
pub(crate) const CAP_DEVICE_CAPS: u32 = 0x8000_0000;

/// A FourCC pixel format code as V4L2 packs it (first character in the low byte).
pub const fn fourcc(code: &[u8; 4]) -> u32 {
    (code[0] as u32) | (code[1] as u32) << 8 | (code[2] as u32) << 16 | (code[3] as u32) << 24
}

pub(crate) const PIX_FMT_MJPEG: u32 = fourcc(b"MJPG");
pub(crate) const PIX_FMT_YUYV: u32 = fourcc(b"YUYV");

/// The FourCC as text, for error messages.
pub(crate) fn fourcc_name(code: u32) -> String {
    code.to_le_bytes().iter().map(|&b| if b.is_ascii_graphic() { b as char } else { '?' }).collect()
}

#[repr(C)]
#[derive(Default)]
pub(crate) struct Capability {
    pub driver: [u8; 16],
    pub card: [u8; 32],
    pub bus_info: [u8; 32],
    pub version: u32,
    pub capabilities: u32,
    pub device_caps: u32,
    pub reserved: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Default, Debug)]
pub(crate) struct PixFormat {
    pub width: u32,
    pub height: u32,
    pub pixelformat: u32,
    pub field: u32,
    pub bytesperline: u32,
    pub sizeimage: u32,
    pub colorspace: u32,
    pub private: u32,
    pub flags: u32,
    pub ycbcr_enc: u32,
    pub quantization: u32,
    pub xfer_func: u32,
}

/// `struct v4l2_format`: the 200-byte union is 8-aligned (other members hold pointers), so it
/// starts at offset 8.
#[repr(C)]
pub(crate) struct Format {
    pub type_: u32,
    _pad: u32,
    pub pix: PixFormat,
    pub raw: [u8; 200 - std::mem::size_of::<PixFormat>()],
    _align: [u64; 0],
}

impl Format {
    pub(crate) fn capture(pix: PixFormat) -> Self {
        let raw = [0; 200 - std::mem::size_of::<PixFormat>()];
        Format { type_: BUF_TYPE_VIDEO_CAPTURE, _pad: 0, pix, raw, _align: [] }
    }
}

#[repr(C)]
#[derive(Clone, Copy, Default)]
pub(crate) struct Fract {
    pub numerator: u32,
    pub denominator: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Default)]
pub(crate) struct CaptureParm {
    pub capability: u32,
    pub capturemode: u32,
    pub timeperframe: Fract,
    pub extendedmode: u32,
    pub readbuffers: u32,
    pub reserved: [u32; 4],
}

/// `struct v4l2_streamparm`: type, then a 200-byte union (only the capture member is used).
#[repr(C)]
pub(crate) struct StreamParm {
    pub type_: u32,
    pub capture: CaptureParm,
    pub raw: [u8; 200 - std::mem::size_of::<CaptureParm>()],
}

impl StreamParm {
    pub(crate) fn capture(capture: CaptureParm) -> Self {
        StreamParm { type_: BUF_TYPE_VIDEO_CAPTURE, capture, raw: [0; 200 - std::mem::size_of::<CaptureParm>()] }
    }
}

#[repr(C)]
#[derive(Default)]
pub(crate) struct RequestBuffers {
    pub count: u32,
    pub type_: u32,
    pub memory: u32,
    pub capabilities: u32,
    pub flags: u8,
    pub reserved: [u8; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Default)]
pub(crate) struct TimeCode {
    pub type_: u32,
    pub flags: u32,
    pub frames: u8,
    pub seconds: u8,
    pub minutes: u8,
    pub hours: u8,
    pub userbits: [u8; 4],
}

/// `struct v4l2_buffer` for single-planar memory-mapped capture (`m` holds the mmap offset).
#[repr(C)]
#[derive(Clone, Copy, Default)]
pub(crate) struct Buffer {
    pub index: u32,
    pub type_: u32,
    pub bytesused: u32,
    pub flags: u32,
    pub field: u32,
    pub timestamp: libc::timeval,
    pub timecode: TimeCode,
    pub sequence: u32,
    pub memory: u32,
    /// The `m` union; for MMAP its low 32 bits are `m.offset` (see [`Buffer::offset`]).
    pub m: u64,
    pub length: u32,
    pub reserved2: u32,
    pub request_fd: u32,
}

impl Buffer {
    pub(crate) fn mmap_capture(index: u32) -> Self {
        Buffer { index, type_: BUF_TYPE_VIDEO_CAPTURE, memory: MEMORY_MMAP, ..Default::default() }
    }

    /// The mmap offset the driver reported (`m.offset`, a u32 inside the 8-byte union).
    pub fn offset(&self) -> u64 {
        self.m & 0xffff_ffff
    }
}

const fn ioc(dir: u64, nr: u64, size: usize) -> u64 {
    dir << 30 | (size as u64) << 16 | (b'V' as u64) << 8 | nr
}
const READ: u64 = 2;
const WRITE: u64 = 1;

pub(crate) const VIDIOC_QUERYCAP: u64 = ioc(READ, 0, std::mem::size_of::<Capability>());
pub(crate) const VIDIOC_S_FMT: u64 = ioc(READ | WRITE, 5, std::mem::size_of::<Format>());
pub(crate) const VIDIOC_REQBUFS: u64 = ioc(READ | WRITE, 8, std::mem::size_of::<RequestBuffers>());
pub(crate) const VIDIOC_QUERYBUF: u64 = ioc(READ | WRITE, 9, std::mem::size_of::<Buffer>());
pub(crate) const VIDIOC_QBUF: u64 = ioc(READ | WRITE, 15, std::mem::size_of::<Buffer>());
pub(crate) const VIDIOC_DQBUF: u64 = ioc(READ | WRITE, 17, std::mem::size_of::<Buffer>());
pub(crate) const VIDIOC_STREAMON: u64 = ioc(WRITE, 18, std::mem::size_of::<libc::c_int>());
pub(crate) const VIDIOC_STREAMOFF: u64 = ioc(WRITE, 19, std::mem::size_of::<libc::c_int>());
pub(crate) const VIDIOC_S_PARM: u64 = ioc(READ | WRITE, 22, std::mem::size_of::<StreamParm>());

/// One ioctl on `fd`, retried on EINTR; `what` names the request in the error.
pub(crate) fn ioctl<T>(fd: &OwnedFd, request: u64, arg: &mut T, what: &str) -> io::Result<()> {
    loop {
        // SAFETY: `arg` is a live, exclusively borrowed `repr(C)` value of the size encoded in
        // `request` (the constants above are derived from these very types).
        let r = unsafe { libc::ioctl(fd.as_raw_fd(), request as _, arg as *mut T) };
        if r >= 0 {
            return Ok(());
        }
        let err = io::Error::last_os_error();
        if err.kind() != io::ErrorKind::Interrupted {
            return Err(io::Error::new(err.kind(), format!("{what}: {err}")));
        }
    }
}

/// A driver buffer mapped into this process; unmapped on drop.
pub(crate) struct MappedBuffer {
    ptr: *mut libc::c_void,
    len: usize,
}

// SAFETY: the mapping is plain shared memory owned by this value; it is only read through `&self`.
unsafe impl Send for MappedBuffer {}

impl MappedBuffer {
    pub fn map(fd: &OwnedFd, offset: u64, len: usize) -> io::Result<MappedBuffer> {
        // SAFETY: a fresh shared read-only mapping of a range the driver reported (QUERYBUF).
        let ptr = unsafe {
            libc::mmap(std::ptr::null_mut(), len, libc::PROT_READ, libc::MAP_SHARED, fd.as_raw_fd(), offset as _)
        };
        if ptr == libc::MAP_FAILED {
            return Err(io::Error::new(io::ErrorKind::Other, format!("mmap: {}", io::Error::last_os_error())));
        }
        Ok(MappedBuffer { ptr, len })
    }

    /// The first `used` bytes (clamped to the mapping).
    pub fn bytes(&self, used: usize) -> &[u8] {
        // SAFETY: `ptr` maps `len` readable bytes for the lifetime of `self`.
        unsafe { std::slice::from_raw_parts(self.ptr as *const u8, used.min(self.len)) }
    }
}

impl Drop for MappedBuffer {
    fn drop(&mut self) {
        // SAFETY: unmapping exactly the range mapped in `map`.
        unsafe { libc::munmap(self.ptr, self.len) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_and_request_codes_match_the_kernel_header() {
        assert_eq!(std::mem::size_of::<Capability>(), 104);
        assert_eq!(std::mem::size_of::<Format>(), 208);
        assert_eq!(std::mem::size_of::<StreamParm>(), 204);
        assert_eq!(std::mem::size_of::<RequestBuffers>(), 20);
        assert_eq!(std::mem::size_of::<Buffer>(), 88);
        assert_eq!(std::mem::offset_of!(Format, pix), 8);
        assert_eq!(std::mem::offset_of!(StreamParm, capture), 4);
        assert_eq!(std::mem::offset_of!(Buffer, timestamp), 24);
        assert_eq!(std::mem::offset_of!(Buffer, sequence), 56);
        assert_eq!(std::mem::offset_of!(Buffer, m), 64);
        assert_eq!(std::mem::offset_of!(Buffer, length), 72);
        // The values of the kernel's _IOR/_IOWR macros on 64-bit Linux.
        assert_eq!(VIDIOC_QUERYCAP, 0x8068_5600);
        assert_eq!(VIDIOC_S_FMT, 0xc0d0_5605);
        assert_eq!(VIDIOC_REQBUFS, 0xc014_5608);
        assert_eq!(VIDIOC_QUERYBUF, 0xc058_5609);
        assert_eq!(VIDIOC_QBUF, 0xc058_560f);
        assert_eq!(VIDIOC_DQBUF, 0xc058_5611);
        assert_eq!(VIDIOC_STREAMON, 0x4004_5612);
        assert_eq!(VIDIOC_STREAMOFF, 0x4004_5613);
        assert_eq!(VIDIOC_S_PARM, 0xc0cc_5616);
        assert_eq!(fourcc_name(PIX_FMT_MJPEG), "MJPG");
        assert_eq!(PIX_FMT_YUYV, 0x5659_5559);
    }

    #[test]
    fn a_non_v4l2_file_is_refused_with_the_request_named() {
        let file = std::fs::File::open("/dev/null").unwrap();
        let fd = OwnedFd::from(file);
        let mut cap = Capability::default();
        let err = ioctl(&fd, VIDIOC_QUERYCAP, &mut cap, "VIDIOC_QUERYCAP").unwrap_err();
        assert!(err.to_string().starts_with("VIDIOC_QUERYCAP: "), "{err}");
    }
}
