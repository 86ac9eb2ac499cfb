//! The record layer of the framed files: the preamble, length-prefixed records
//! decoded under a memory limit, the end marker (the layout is in [`super`]).

use std::io::{Read, Write};

use serde::Serialize;
use serde::de::DeserializeOwned;

use super::{
    Framed, MAX_FRAME_BYTES, MAX_HEADER_BYTES, OLDEST_STREAM_VERSION, STREAM_MAGIC, STREAM_VERSION,
};
use crate::error::TypesError;

/// Bytes before the header record: magic and version.
const PREAMBLE: usize = 10;

/// The bincode configuration of every payload (the limit is not part of the
/// encoding).
pub(super) fn config() -> bincode::config::Configuration {
    bincode::config::standard()
}

/// Decodes with a bincode limit of `L` bytes of claimed memory.
fn decode_with_limit<V: DeserializeOwned, const L: usize>(
    bytes: &[u8],
) -> Result<(V, usize), bincode::error::DecodeError> {
    bincode::serde::decode_from_slice(bytes, config().with_limit::<L>())
}

/// Decodes a payload with a memory limit of about 8x its length (at least
/// 4 KiB): a record can never make the decoder allocate much more than the
/// bytes that are really there (a tiny record claiming a 1 GB string fails).
pub(super) fn decode_bounded<V: DeserializeOwned>(
    bytes: &[u8],
) -> Result<(V, usize), bincode::error::DecodeError> {
    let need = bytes.len().saturating_mul(8);
    if need <= 1 << 12 {
        decode_with_limit::<V, { 1 << 12 }>(bytes)
    } else if need <= 1 << 16 {
        decode_with_limit::<V, { 1 << 16 }>(bytes)
    } else if need <= 1 << 20 {
        decode_with_limit::<V, { 1 << 20 }>(bytes)
    } else if need <= 1 << 24 {
        decode_with_limit::<V, { 1 << 24 }>(bytes)
    } else {
        decode_with_limit::<V, { 8 * MAX_FRAME_BYTES }>(bytes)
    }
}

/// Writes a framed file: preamble and header on creation, items, then the end
/// marker on [`Writer::finish`] (a file without it reads as truncated).
#[derive(Debug)]
pub(super) struct Writer<W: Write, T: Framed> {
    w: W,
    pub(super) offset: u64,
    pub(super) count: u64,
    _item: std::marker::PhantomData<T>,
}

fn encode<T: Serialize>(
    what: &'static str,
    offset: u64,
    v: &T,
    max: usize,
) -> Result<Vec<u8>, TypesError> {
    let bytes = bincode::serde::encode_to_vec(v, config()).map_err(|e| TypesError::Binary {
        what,
        offset,
        message: format!("cannot encode: {e}"),
    })?;
    if bytes.is_empty() || bytes.len() > max {
        return Err(TypesError::Binary {
            what,
            offset,
            message: format!("record of {} bytes, allowed 1..={max}", bytes.len()),
        });
    }
    Ok(bytes)
}

impl<W: Write, T: Framed> Writer<W, T> {
    pub(super) fn new(mut w: W, header: &T::Header) -> Result<Self, TypesError> {
        T::check_header(header).map_err(|message| TypesError::Binary {
            what: T::WHAT,
            offset: PREAMBLE as u64,
            message: format!("invalid header: {message}"),
        })?;
        let bytes = encode(T::WHAT, PREAMBLE as u64, header, MAX_HEADER_BYTES)?;
        let io = |e| TypesError::io(format!("writing {} header", T::WHAT), e);
        w.write_all(&T::MAGIC).map_err(io)?;
        w.write_all(&STREAM_VERSION.to_le_bytes()).map_err(io)?;
        let mut me = Writer {
            w,
            offset: PREAMBLE as u64,
            count: 0,
            _item: std::marker::PhantomData,
        };
        me.put(&bytes)?;
        Ok(me)
    }

    fn put(&mut self, bytes: &[u8]) -> Result<(), TypesError> {
        let io = |e| TypesError::io(format!("writing {}", T::WHAT), e);
        // `encode` bounds the length by MAX_FRAME_BYTES < u32::MAX.
        self.w
            .write_all(&(bytes.len() as u32).to_le_bytes())
            .map_err(io)?;
        self.w.write_all(bytes).map_err(io)?;
        self.offset += 4 + bytes.len() as u64;
        Ok(())
    }

    pub(super) fn write(&mut self, item: &T, header: &T::Header) -> Result<(), TypesError> {
        item.check(header).map_err(|message| TypesError::Binary {
            what: T::WHAT,
            offset: self.offset,
            message: format!("invalid item {}: {message}", self.count),
        })?;
        let bytes = encode(T::WHAT, self.offset, item, MAX_FRAME_BYTES)?;
        self.put(&bytes)?;
        self.count += 1;
        Ok(())
    }

    pub(super) fn finish(mut self) -> Result<W, TypesError> {
        let io = |e| TypesError::io(format!("finishing {}", T::WHAT), e);
        self.w.write_all(&0u32.to_le_bytes()).map_err(io)?;
        self.w.write_all(&self.count.to_le_bytes()).map_err(io)?;
        self.w.flush().map_err(io)?;
        Ok(self.w)
    }
}

/// Reads a framed file strictly, tracking the byte offset.
#[derive(Debug)]
pub(super) struct Reader<R: Read, T: Framed> {
    r: R,
    pub(super) offset: u64,
    pub(super) count: u64,
    done: bool,
    pub(super) header: T::Header,
    /// The file's format version (items of version 1 are upgraded as read).
    version: u16,
}

fn bin_err(what: &'static str, offset: u64, message: impl Into<String>) -> TypesError {
    TypesError::Binary {
        what,
        offset,
        message: message.into(),
    }
}

/// Reads up to `n` bytes (fewer only at EOF), growing the buffer with the
/// data actually present.
fn read_up_to<R: Read>(
    r: &mut R,
    n: usize,
    what: &'static str,
    offset: u64,
) -> Result<Vec<u8>, TypesError> {
    let mut buf = Vec::new();
    r.by_ref()
        .take(n as u64)
        .read_to_end(&mut buf)
        .map_err(|e| TypesError::io(format!("reading {what} at byte offset {offset}"), e))?;
    Ok(buf)
}

/// Reads exactly `N` bytes or reports the truncation.
fn read_array<R: Read, const N: usize>(
    r: &mut R,
    what: &'static str,
    offset: u64,
    name: &str,
) -> Result<[u8; N], TypesError> {
    let got = read_up_to(r, N, what, offset)?;
    got.as_slice().try_into().map_err(|_| {
        bin_err(
            what,
            offset,
            format!("truncated {name}: {} of {N} bytes present", got.len()),
        )
    })
}

impl<R: Read, T: Framed> Reader<R, T> {
    pub(super) fn open(mut r: R) -> Result<Self, TypesError> {
        let w = T::WHAT;
        let magic: [u8; 8] = read_array(&mut r, w, 0, "magic")?;
        if magic != T::MAGIC {
            return Err(bin_err(
                w,
                0,
                format!(
                    "wrong magic {:?}, expected {:?}",
                    String::from_utf8_lossy(&magic),
                    String::from_utf8_lossy(&T::MAGIC)
                ),
            ));
        }
        let version = u16::from_le_bytes(read_array(&mut r, w, 8, "version")?);
        if !(OLDEST_STREAM_VERSION..=STREAM_VERSION).contains(&version) {
            return Err(bin_err(
                w,
                8,
                format!(
                    "unknown format version {version}, this build reads versions \
                     {OLDEST_STREAM_VERSION} to {STREAM_VERSION}"
                ),
            ));
        }
        let mut offset = PREAMBLE as u64;
        let bytes = match Self::record(&mut r, &mut offset, MAX_HEADER_BYTES, "header")? {
            Some(b) => b,
            None => {
                return Err(bin_err(
                    w,
                    PREAMBLE as u64,
                    "end marker where the header belongs",
                ));
            }
        };
        let header: T::Header = if version <= 2 {
            T::upgrade_header(Self::decode::<T::V2Header>(
                &bytes,
                PREAMBLE as u64,
                "header",
            )?)
        } else {
            Self::decode(&bytes, PREAMBLE as u64, "header")?
        };
        T::check_header(&header)
            .map_err(|m| bin_err(w, PREAMBLE as u64, format!("invalid header: {m}")))?;
        Ok(Reader {
            r,
            offset,
            count: 0,
            done: false,
            header,
            version,
        })
    }

    /// The next record's payload, or `None` at the end marker (offset advanced).
    fn record(
        r: &mut R,
        offset: &mut u64,
        max: usize,
        name: &str,
    ) -> Result<Option<Vec<u8>>, TypesError> {
        let w = T::WHAT;
        let start = *offset;
        let len = read_up_to(r, 4, w, start)?;
        let len: [u8; 4] = match len.len() {
            4 => [len[0], len[1], len[2], len[3]],
            0 => {
                return Err(bin_err(
                    w,
                    start,
                    format!("truncated: file ends where a {name} or the end marker should start"),
                ));
            }
            k => {
                return Err(bin_err(
                    w,
                    start,
                    format!("truncated {name} length: {k} of 4 bytes present"),
                ));
            }
        };
        let len = u32::from_le_bytes(len) as usize;
        *offset += 4;
        if len == 0 {
            return Ok(None);
        }
        if len > max {
            return Err(bin_err(
                w,
                start,
                format!("oversized {name}: {len} bytes, at most {max} allowed"),
            ));
        }
        let bytes = read_up_to(r, len, w, *offset)?;
        if bytes.len() < len {
            return Err(bin_err(
                w,
                start,
                format!("truncated {name}: {} of {len} bytes present", bytes.len()),
            ));
        }
        *offset += len as u64;
        Ok(Some(bytes))
    }

    fn decode<V: DeserializeOwned>(bytes: &[u8], start: u64, name: &str) -> Result<V, TypesError> {
        let w = T::WHAT;
        let (v, used) = decode_bounded::<V>(bytes)
            .map_err(|e| bin_err(w, start, format!("cannot decode {name}: {e}")))?;
        if used != bytes.len() {
            return Err(bin_err(
                w,
                start + 4 + used as u64,
                format!(
                    "{} trailing bytes inside the {name} record",
                    bytes.len() - used
                ),
            ));
        }
        Ok(v)
    }

    pub(super) fn next(&mut self) -> Result<Option<T>, TypesError> {
        if self.done {
            return Ok(None);
        }
        let w = T::WHAT;
        let start = self.offset;
        let name = if T::MAGIC == STREAM_MAGIC {
            "frame"
        } else {
            "answer"
        };
        let Some(bytes) = Self::record(&mut self.r, &mut self.offset, MAX_FRAME_BYTES, name)?
        else {
            return self.end(start).map(|()| None);
        };
        let item: T = if self.version == 1 {
            T::upgrade(Self::decode::<T::V1>(&bytes, start, name)?)
        } else {
            Self::decode(&bytes, start, name)?
        };
        item.check(&self.header)
            .map_err(|m| bin_err(w, start, format!("invalid {name} {}: {m}", self.count)))?;
        self.count += 1;
        Ok(Some(item))
    }

    fn end(&mut self, marker: u64) -> Result<(), TypesError> {
        let w = T::WHAT;
        let count = u64::from_le_bytes(read_array(&mut self.r, w, self.offset, "end marker")?);
        if count != self.count {
            return Err(bin_err(
                w,
                marker,
                format!(
                    "end marker counts {count} records, the file has {}",
                    self.count
                ),
            ));
        }
        self.offset += 8;
        let rest = read_up_to(&mut self.r, 1, w, self.offset)?;
        if !rest.is_empty() {
            return Err(bin_err(
                w,
                self.offset,
                "trailing bytes after the end marker",
            ));
        }
        self.done = true;
        Ok(())
    }
}
