//! A bounds-checked walk over the records of an MCAP file held in memory, shared by the reader
//! (strict: any defect is an error) and `recover` (salvage: keep every complete, CRC-valid chunk,
//! stop at the first break in the record framing). Chunks are decoded and CRC-checked whole before
//! any of their records is handed on, so a chunk is either used completely or not at all.
//!
//! Only record bodies that passed our own length checks reach the `mcap` crate's parsers, and
//! decompression is capped, so a corrupt length field cannot make us read out of bounds or
//! allocate without limit.

use super::RecordError;
use mcap::records::{Record, op};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;

/// Largest decompressed chunk we accept. Our writer closes chunks at a few MiB; anything near
/// this is a corrupt size field.
pub(crate) const MAX_CHUNK_BYTES: u64 = 256 * 1024 * 1024;

/// Opcode + length prefix of every record.
const RECORD_PREFIX: u64 = 9;
const FOOTER_BODY: u64 = 20;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum ScanMode {
    /// A finished file: magic at both ends, all CRCs valid, nothing missing.
    Strict,
    /// A partial or damaged file: take what is intact.
    Salvage,
}

/// A schema record.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct SchemaInfo {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

/// A channel record.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct ChannelInfo {
    pub id: u16,
    pub schema_id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

/// A message, borrowing its payload from the file or the decompressed chunk.
#[derive(Clone, Copy, Debug)]
pub(crate) struct MessageRef<'a> {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: &'a [u8],
}

/// One record handed to the visitor.
pub(crate) enum Item<'a> {
    Schema(SchemaInfo),
    Channel(ChannelInfo),
    Message(MessageRef<'a>),
    Metadata { name: String, map: BTreeMap<String, String> },
}

/// What a scan found besides the records.
#[derive(Clone, Debug, Default)]
pub(crate) struct ScanReport {
    pub library: String,
    /// The data-end record was reached (and, in strict mode, the summary and footer validated).
    pub complete: bool,
    pub chunks_ok: u64,
    /// Chunks skipped in salvage mode: (offset, reason, record bytes).
    pub chunks_bad: Vec<(u64, String, u64)>,
    /// Offset just past the last record whose framing was intact.
    pub good_end: u64,
    /// Salvage mode: where and why the walk stopped before the data-end record.
    pub stopped: Option<(u64, String)>,
}

enum Defect {
    Truncated(String),
    Corrupt(String),
}

fn defect_error(path: &Path, offset: u64, d: Defect) -> RecordError {
    match d {
        Defect::Truncated(what) => RecordError::Truncated { path: path.to_path_buf(), offset, what },
        Defect::Corrupt(what) => RecordError::Corrupt { path: path.to_path_buf(), offset, what },
    }
}

fn op_name(opcode: u8) -> String {
    let name = match opcode {
        op::HEADER => "header",
        op::FOOTER => "footer",
        op::SCHEMA => "schema",
        op::CHANNEL => "channel",
        op::MESSAGE => "message",
        op::CHUNK => "chunk",
        op::MESSAGE_INDEX => "message index",
        op::CHUNK_INDEX => "chunk index",
        op::ATTACHMENT => "attachment",
        op::ATTACHMENT_INDEX => "attachment index",
        op::STATISTICS => "statistics",
        op::METADATA => "metadata",
        op::METADATA_INDEX => "metadata index",
        op::SUMMARY_OFFSET => "summary offset",
        op::DATA_END => "data end",
        _ => return format!("record 0x{opcode:02x}"),
    };
    format!("{name} record")
}

/// The record at `pos`: (opcode, body, end offset), or what is wrong with its framing.
fn frame_at(bytes: &[u8], pos: u64) -> Result<(u8, &[u8], u64), Defect> {
    let len = bytes.len() as u64;
    let remaining = len.saturating_sub(pos);
    if remaining < RECORD_PREFIX {
        return Err(Defect::Truncated(format!("record header cut off ({remaining} of {RECORD_PREFIX} bytes)")));
    }
    let p = pos as usize;
    let opcode = bytes[p];
    let mut len_bytes = [0u8; 8];
    len_bytes.copy_from_slice(&bytes[p + 1..p + 9]);
    let body_len = u64::from_le_bytes(len_bytes);
    let available = remaining - RECORD_PREFIX;
    if body_len > available {
        return Err(Defect::Truncated(format!(
            "{} claims {body_len} bytes but only {available} remain",
            op_name(opcode)
        )));
    }
    let start = p + RECORD_PREFIX as usize;
    let end = start + body_len as usize;
    Ok((opcode, &bytes[start..end], end as u64))
}

fn parse<'a>(opcode: u8, body: &'a [u8]) -> Result<Record<'a>, Defect> {
    if let Err(what) = lengths_fit(opcode, body) {
        return Err(Defect::Corrupt(format!("malformed {}: {what}", op_name(opcode))));
    }
    mcap::parse_record(opcode, body).map_err(|e| Defect::Corrupt(format!("malformed {}: {e}", op_name(opcode))))
}

/// The parser reserves what a length prefix announces before it reads: check every string, byte
/// and map length of the records that have them against the record's own body first, so a
/// crafted 4 GiB length is an error here, not a 4 GiB allocation.
fn lengths_fit(opcode: u8, body: &[u8]) -> Result<(), String> {
    #[derive(Clone, Copy)]
    enum F {
        Fixed(usize),
        Str,
        Map,
    }
    let layout: &[F] = match opcode {
        op::HEADER => &[F::Str, F::Str],
        op::SCHEMA => &[F::Fixed(2), F::Str, F::Str, F::Str],
        op::CHANNEL => &[F::Fixed(4), F::Str, F::Str, F::Map],
        op::METADATA => &[F::Str, F::Map],
        op::CHUNK => &[F::Fixed(8 + 8 + 8 + 4), F::Str],
        _ => return Ok(()),
    };
    let len_at = |at: usize| -> Result<usize, String> {
        let b = body.get(at..at + 4).ok_or("cut short in a length")?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    };
    let mut at = 0usize;
    for field in layout {
        match field {
            F::Fixed(n) => at += n,
            F::Str | F::Map => {
                let n = len_at(at)?;
                if n > body.len().saturating_sub(at + 4) {
                    return Err(format!(
                        "a length of {n} bytes at offset {at} runs past the record's {} bytes",
                        body.len()
                    ));
                }
                if let F::Map = field {
                    let end = at + 4 + n;
                    let mut k = at + 4;
                    while k < end {
                        let s = len_at(k)?;
                        if s > end.saturating_sub(k + 4) {
                            return Err(format!("a map string of {s} bytes at offset {k} runs past its map"));
                        }
                        k += 4 + s;
                    }
                }
                at += 4 + n;
            }
        }
    }
    Ok(())
}

/// Decompress a chunk body and check its CRC.
fn chunk_records(body: &[u8]) -> Result<Cow<'_, [u8]>, String> {
    let Record::Chunk { header, data } =
        mcap::parse_record(op::CHUNK, body).map_err(|e| format!("malformed chunk header: {e}"))?
    else {
        return Err("chunk record did not parse as a chunk".to_string());
    };
    let size = header.uncompressed_size;
    if size > MAX_CHUNK_BYTES {
        return Err(format!("chunk claims {size} uncompressed bytes (limit {MAX_CHUNK_BYTES})"));
    }
    let data: &[u8] = match data {
        Cow::Borrowed(d) => d,
        // parse_record borrows from its input; an owned buffer would be a library change.
        Cow::Owned(_) => return Err("chunk data was not borrowed".to_string()),
    };
    let raw: Cow<'_, [u8]> = match header.compression.as_str() {
        "" => Cow::Borrowed(data),
        "zstd" => Cow::Owned(
            zstd::bulk::decompress(data, size as usize).map_err(|e| format!("zstd chunk does not decompress: {e}"))?,
        ),
        "lz4" => {
            let mut out = Vec::with_capacity(size as usize);
            lz4::Decoder::new(data)
                .and_then(|d| d.take(size + 1).read_to_end(&mut out))
                .map_err(|e| format!("lz4 chunk does not decompress: {e}"))?;
            Cow::Owned(out)
        }
        other => return Err(format!("chunk compression {other:?} is not supported")),
    };
    if raw.len() as u64 != size {
        return Err(format!("chunk holds {} bytes, its header says {size}", raw.len()));
    }
    if header.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&raw);
        if crc != header.uncompressed_crc {
            return Err(format!("chunk CRC mismatch (stored {:08x}, computed {crc:08x})", header.uncompressed_crc));
        }
    }
    Ok(raw)
}

/// Parse the records of a decoded chunk; only schema, channel and message records are kept.
fn parse_chunk_items(raw: &[u8]) -> Result<Vec<Item<'_>>, String> {
    let mut items = Vec::new();
    let mut pos = 0u64;
    while pos < raw.len() as u64 {
        let (opcode, body, end) = frame_at(raw, pos).map_err(|d| match d {
            Defect::Truncated(w) | Defect::Corrupt(w) => format!("inside chunk at {pos}: {w}"),
        })?;
        if matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE) {
            let record = parse(opcode, body).map_err(|d| match d {
                Defect::Truncated(w) | Defect::Corrupt(w) => format!("inside chunk at {pos}: {w}"),
            })?;
            if let Some(item) = to_item(record) {
                items.push(item);
            }
        }
        pos = end;
    }
    Ok(items)
}

fn to_item(record: Record<'_>) -> Option<Item<'_>> {
    match record {
        Record::Schema { header, data } => Some(Item::Schema(SchemaInfo {
            id: header.id,
            name: header.name,
            encoding: header.encoding,
            data: data.into_owned(),
        })),
        Record::Channel(c) => Some(Item::Channel(ChannelInfo {
            id: c.id,
            schema_id: c.schema_id,
            topic: c.topic,
            message_encoding: c.message_encoding,
            metadata: c.metadata,
        })),
        Record::Message { header, data } => match data {
            Cow::Borrowed(data) => Some(Item::Message(MessageRef {
                channel_id: header.channel_id,
                sequence: header.sequence,
                log_time: header.log_time,
                publish_time: header.publish_time,
                data,
            })),
            Cow::Owned(_) => None,
        },
        Record::Metadata(m) => Some(Item::Metadata { name: m.name, map: m.metadata }),
        _ => None,
    }
}

/// Walk `bytes` (the content of `path`) and hand every schema, channel, message and metadata
/// record to `visit`, in file order.
pub(crate) fn scan(
    path: &Path,
    bytes: &[u8],
    mode: ScanMode,
    visit: &mut dyn FnMut(Item<'_>) -> Result<(), RecordError>,
) -> Result<ScanReport, RecordError> {
    let magic = mcap::MAGIC;
    let mut report = ScanReport::default();
    if bytes.is_empty() {
        return Err(RecordError::Empty { path: path.to_path_buf() });
    }
    if bytes.len() < magic.len() {
        if !magic.starts_with(bytes) {
            return Err(RecordError::NotMcap { path: path.to_path_buf() });
        }
        let what = format!("file is {} bytes, shorter than the {}-byte MCAP magic", bytes.len(), magic.len());
        return match mode {
            ScanMode::Strict => Err(defect_error(path, 0, Defect::Truncated(what))),
            ScanMode::Salvage => {
                report.stopped = Some((0, what));
                Ok(report)
            }
        };
    }
    if &bytes[..magic.len()] != magic {
        return Err(RecordError::NotMcap { path: path.to_path_buf() });
    }
    let mut pos = magic.len() as u64;
    report.good_end = pos;
    let stop = |report: &mut ScanReport, at: u64, d: Defect| -> Result<(), RecordError> {
        match mode {
            ScanMode::Strict => Err(defect_error(path, at, d)),
            ScanMode::Salvage => {
                let (Defect::Truncated(w) | Defect::Corrupt(w)) = d;
                report.stopped = Some((at, w));
                Ok(())
            }
        }
    };
    let mut first = true;
    loop {
        if pos == bytes.len() as u64 {
            if mode == ScanMode::Strict {
                return Err(defect_error(
                    path,
                    pos,
                    Defect::Truncated(
                        "file ends before its data-end record: it was not finished (recover it)".to_string(),
                    ),
                ));
            }
            break;
        }
        let (opcode, body, end) = match frame_at(bytes, pos) {
            Ok(f) => f,
            Err(d) => {
                stop(&mut report, pos, d)?;
                break;
            }
        };
        if first {
            first = false;
            if opcode != op::HEADER {
                stop(
                    &mut report,
                    pos,
                    Defect::Corrupt(format!("first record is a {}, not a header", op_name(opcode))),
                )?;
                break;
            }
        }
        match opcode {
            op::HEADER => match parse(opcode, body) {
                Ok(Record::Header(h)) => report.library = h.library,
                Ok(_) => {}
                Err(d) => {
                    stop(&mut report, pos, d)?;
                    break;
                }
            },
            op::CHUNK => {
                let decoded = chunk_records(body);
                // The whole chunk is parsed before any record is visited: all or nothing.
                let parsed = match &decoded {
                    Ok(raw) => parse_chunk_items(raw),
                    Err(what) => Err(what.clone()),
                };
                match parsed {
                    Ok(items) => {
                        for item in items {
                            visit(item)?;
                        }
                        report.chunks_ok += 1;
                    }
                    Err(what) => match mode {
                        ScanMode::Strict => {
                            return Err(defect_error(path, pos, Defect::Corrupt(what)));
                        }
                        ScanMode::Salvage => report.chunks_bad.push((pos, what, end - pos)),
                    },
                }
            }
            op::SCHEMA | op::CHANNEL | op::MESSAGE | op::METADATA => match parse(opcode, body) {
                Ok(record) => {
                    if let Some(item) = to_item(record) {
                        visit(item)?;
                    }
                }
                Err(d) => {
                    stop(&mut report, pos, d)?;
                    break;
                }
            },
            op::DATA_END => {
                report.good_end = end;
                report.complete = true;
                if mode == ScanMode::Strict {
                    check_data_end(path, bytes, pos, body)?;
                    check_summary_and_footer(path, bytes, end)?;
                }
                return Ok(report);
            }
            op::FOOTER => {
                stop(&mut report, pos, Defect::Corrupt("footer record before the data-end record".to_string()))?;
                break;
            }
            // Message indexes, attachments and unknown records carry nothing we read.
            _ => {}
        }
        pos = end;
        report.good_end = pos;
    }
    Ok(report)
}

fn check_data_end(path: &Path, bytes: &[u8], pos: u64, body: &[u8]) -> Result<(), RecordError> {
    let Record::DataEnd(data_end) = parse(op::DATA_END, body).map_err(|d| defect_error(path, pos, d))? else {
        return Err(defect_error(path, pos, Defect::Corrupt("data-end record did not parse".to_string())));
    };
    if data_end.data_section_crc != 0 {
        let crc = crc32fast::hash(&bytes[..pos as usize]);
        if crc != data_end.data_section_crc {
            return Err(defect_error(
                path,
                pos,
                Defect::Corrupt(format!(
                    "data section CRC mismatch (stored {:08x}, computed {crc:08x})",
                    data_end.data_section_crc
                )),
            ));
        }
    }
    Ok(())
}

fn check_summary_and_footer(path: &Path, bytes: &[u8], summary_start: u64) -> Result<(), RecordError> {
    let len = bytes.len() as u64;
    let mut pos = summary_start;
    loop {
        let (opcode, body, end) = frame_at(bytes, pos).map_err(|d| defect_error(path, pos, d))?;
        if opcode == op::FOOTER {
            if body.len() as u64 != FOOTER_BODY {
                return Err(defect_error(
                    path,
                    pos,
                    Defect::Corrupt(format!("footer is {} bytes, expected {FOOTER_BODY}", body.len())),
                ));
            }
            let Record::Footer(footer) = parse(op::FOOTER, body).map_err(|d| defect_error(path, pos, d))? else {
                return Err(defect_error(path, pos, Defect::Corrupt("footer record did not parse".to_string())));
            };
            if footer.summary_crc != 0 {
                // The CRC runs from the start of the summary through the footer's offset fields.
                let crc_end = (pos + RECORD_PREFIX + 16) as usize;
                let crc = crc32fast::hash(&bytes[summary_start as usize..crc_end]);
                if crc != footer.summary_crc {
                    return Err(defect_error(
                        path,
                        pos,
                        Defect::Corrupt(format!(
                            "summary CRC mismatch (stored {:08x}, computed {crc:08x})",
                            footer.summary_crc
                        )),
                    ));
                }
            }
            let magic = mcap::MAGIC;
            let tail = &bytes[end as usize..];
            if tail.len() < magic.len() {
                return Err(defect_error(path, end, Defect::Truncated("end magic cut off".to_string())));
            }
            if &tail[..magic.len()] != magic {
                return Err(defect_error(path, end, Defect::Corrupt("bad end magic".to_string())));
            }
            if end + magic.len() as u64 != len {
                return Err(defect_error(
                    path,
                    end + magic.len() as u64,
                    Defect::Corrupt("bytes after the end magic".to_string()),
                ));
            }
            return Ok(());
        }
        pos = end;
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn a_header_announcing_a_4_gib_string_is_refused_before_it_is_read() {
        let mut body = u32::MAX.to_le_bytes().to_vec();
        body.extend_from_slice(b"ros2");
        let err = lengths_fit(op::HEADER, &body).unwrap_err();
        assert!(err.contains("4294967295") && err.contains("runs past"), "{err}");
        let mut good = 4u32.to_le_bytes().to_vec();
        good.extend_from_slice(b"ros2");
        good.extend_from_slice(&0u32.to_le_bytes());
        assert!(lengths_fit(op::HEADER, &good).is_ok());
        // A metadata map whose inner string claims more than the map holds.
        let mut meta = 1u32.to_le_bytes().to_vec();
        meta.push(b'm');
        meta.extend_from_slice(&8u32.to_le_bytes());
        meta.extend_from_slice(&u32::MAX.to_le_bytes());
        meta.extend_from_slice(b"abcd");
        assert!(lengths_fit(op::METADATA, &meta).unwrap_err().contains("past its map"));
    }

    #[test]
    fn tiny_inputs_give_typed_errors() {
        let p = Path::new("x.mcap");
        let mut none = |_: Item<'_>| Ok(());
        assert!(matches!(scan(p, b"", ScanMode::Strict, &mut none), Err(RecordError::Empty { .. })));
        assert!(matches!(scan(p, b"hello world", ScanMode::Strict, &mut none), Err(RecordError::NotMcap { .. })));
        assert!(matches!(
            scan(p, &mcap::MAGIC[..5], ScanMode::Strict, &mut none),
            Err(RecordError::Truncated { offset: 0, .. })
        ));
        let r = scan(p, &mcap::MAGIC[..5], ScanMode::Salvage, &mut none).unwrap();
        assert!(r.stopped.is_some());
        // Magic followed by a record length that points past the end.
        let mut b = mcap::MAGIC.to_vec();
        b.push(op::HEADER);
        b.extend_from_slice(&u64::MAX.to_le_bytes());
        let err = scan(p, &b, ScanMode::Strict, &mut none).unwrap_err();
        assert!(err.to_string().contains("claims"), "{err}");
    }
}
