//! The CSV form of a point cloud (FORMAT.md, "Labelled point cloud"), read with
//! the `csv` crate so that files other tools write read as well: quoted headers
//! and fields (R's `write.csv`), columns in any order, extra columns such as
//! pandas' index (ignored with a warning), CRLF line ends, a UTF-8 BOM.

use std::collections::{HashMap, VecDeque};
use std::io::{self, BufWriter, Read, Write};
use std::path::Path;

use glam::DVec2;

use super::{CloudPoint, PointCloud};
use crate::error::TypesError;
use crate::scenario::Area;

/// Longest line (bytes, with its line break) [`read_csv`] accepts: a file without
/// line breaks must not be read into memory as one line.
pub const MAX_CSV_LINE_BYTES: usize = 1 << 20;

/// A cloud read from CSV with the counts of the rows that were skipped.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CsvCloud {
    /// The points read.
    pub cloud: PointCloud,
    /// Rows with a NaN or infinite x, y or risk (skipped, never used).
    pub skipped_non_finite: usize,
    /// Rows outside the area given to [`read_csv`] (skipped).
    pub skipped_outside_area: usize,
    /// Header names of the columns that are not point fields (e.g. pandas' empty
    /// index header), in file order; their values were not read.
    pub ignored_columns: Vec<String>,
}

/// The point fields, in the order [`write_csv`] writes them.
const COLUMNS: [&str; 6] = ["x", "y", "risk", "class", "vx", "vy"];
const X: usize = 0;
const Y: usize = 1;
const RISK: usize = 2;
const CLASS: usize = 3;
const VX: usize = 4;
const VY: usize = 5;

/// What [`read_csv`] needs from a header, for its messages.
const HEADER_RULE: &str = "columns x, y and risk (optional: class, and vx with vy), \
                           named in any order";

/// Writes `cloud` as CSV with the header `x,y,risk,class,vx,vy` (class empty for
/// [`CloudPoint::NO_CLASS`]; velocities in m/s, 0 for static points). Numbers use
/// Rust's shortest round-trip format, so reading the file back gives the same values.
/// A class name with a comma or a quote is quoted; one with a control character
/// (line breaks included) is refused, as [`read_csv`] refuses it.
pub fn write_csv<W: Write>(w: W, cloud: &PointCloud) -> Result<(), TypesError> {
    for (i, c) in cloud.classes.iter().enumerate() {
        if c.contains(char::is_control) {
            return Err(TypesError::field(
                "point cloud",
                format!("classes[{i}]"),
                format!("class name {c:?} contains a control character; CSV cannot hold it"),
            ));
        }
    }
    let io = |e: csv::Error| match e.into_kind() {
        csv::ErrorKind::Io(e) => TypesError::io("writing CSV", e),
        other => TypesError::io("writing CSV", io::Error::other(format!("{other:?}"))),
    };
    let mut w = csv::WriterBuilder::new()
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(BufWriter::new(w));
    w.write_record(COLUMNS).map_err(io)?;
    let mut rec = csv::ByteRecord::new();
    let mut num = String::new();
    for p in &cloud.points {
        rec.clear();
        for (k, v) in [p.pos.x, p.pos.y, p.risk, f64::NAN, p.vel.x, p.vel.y]
            .into_iter()
            .enumerate()
        {
            if k == CLASS {
                rec.push_field(cloud.class_name(p).unwrap_or("").as_bytes());
            } else {
                use std::fmt::Write as _;
                num.clear();
                let _ = write!(num, "{v}");
                rec.push_field(num.as_bytes());
            }
        }
        w.write_byte_record(&rec).map_err(io)?;
    }
    let mut inner = w.into_inner().map_err(|e| {
        TypesError::io(
            "writing CSV",
            io::Error::new(e.error().kind(), e.to_string()),
        )
    })?;
    inner.flush().map_err(|e| TypesError::io("writing CSV", e))
}

/// Writes `cloud` to the CSV file `path`; errors name the file.
pub fn write_csv_path(path: impl AsRef<Path>, cloud: &PointCloud) -> Result<(), TypesError> {
    let path = path.as_ref();
    let f =
        std::fs::File::create(path).map_err(|e| TypesError::io("creating CSV", e).in_file(path))?;
    write_csv(f, cloud).map_err(|e| e.in_file(path))
}

/// Reads a CSV cloud: a header naming the columns, then one point a record.
///
/// - The header must name `x`, `y` and `risk`, and may name `class` and `vx`
///   with `vy` (case and surrounding blanks ignored), in any order; other columns
///   (pandas' index, a timestamp) are ignored, listed in
///   [`CsvCloud::ignored_columns`] and logged as a warning. Without `vx, vy` the
///   points are at rest; without `class` they have [`CloudPoint::NO_CLASS`].
/// - Fields may be quoted (`"x","y"`, as R writes them); LF or CRLF line ends; a
///   UTF-8 byte order mark before the header is skipped; blank lines are ignored.
/// - Errors name the line and column: a header without a needed column or with
///   one twice, a record with another number of fields than the header, a field
///   that is not a number, a negative risk, a class with a control character,
///   text that is not UTF-8, a line longer than [`MAX_CSV_LINE_BYTES`].
/// - Rows with NaN/inf values (velocities included) are skipped and counted; if
///   `area` is given, rows outside it are skipped and counted. Classes are numbered
///   in order of first appearance; an empty class field gives
///   [`CloudPoint::NO_CLASS`].
pub fn read_csv<R: Read>(r: R, area: Option<&Area>) -> Result<CsvCloud, TypesError> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        // Untrimmed, so line breaks inside quoted fields can be counted.
        .trim(csv::Trim::None)
        .from_reader(LineCap::new(r));
    let mut out = CsvCloud::default();
    let mut class_index: HashMap<String, u32> = HashMap::new();
    let mut layout: Option<Layout> = None;
    let mut rec = csv::ByteRecord::new();
    loop {
        match reader.read_byte_record(&mut rec) {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => return Err(read_error(e, reader.get_ref())),
        }
        // The parser's line count misses blank CRLF lines and its record start
        // precedes skipped blank lines; its position after the record is right. So:
        // the line of the record's last byte, less the line breaks inside quotes.
        let end = reader.position().byte().saturating_sub(1);
        let inside: usize = rec.iter().map(line_breaks).sum();
        let cap = reader.get_mut();
        // A quote left open at the end of the file holds the file's last break.
        let open_quote = usize::from(cap.at_last_break(end));
        let line = (cap.line_at(end) + open_quote)
            .saturating_sub(inside)
            .max(1);
        // A line of blanks is one empty field; `,,` is a record of empty fields.
        if rec.len() == 1 && rec[0].trim_ascii().is_empty() {
            continue;
        }
        let Some(l) = &layout else {
            let l = Layout::from_header(line, &rec)?;
            out.ignored_columns = l.ignored();
            if !out.ignored_columns.is_empty() {
                tracing::warn!(
                    "CSV line {line}: ignoring columns {:?} (not one of {})",
                    out.ignored_columns,
                    COLUMNS.join(", ")
                );
            }
            layout = Some(l);
            continue;
        };
        l.read_row(line, &rec, area, &mut out, &mut class_index)?;
    }
    if layout.is_none() {
        return Err(TypesError::csv_line(
            reader.get_ref().lines().max(1),
            format!("empty file: expected a header with the {HEADER_RULE}"),
        ));
    }
    Ok(out)
}

/// Reads the CSV file `path` (see [`read_csv`]); errors name the file.
pub fn read_csv_path(path: impl AsRef<Path>, area: Option<&Area>) -> Result<CsvCloud, TypesError> {
    let path = path.as_ref();
    let f =
        std::fs::File::open(path).map_err(|e| TypesError::io("opening CSV", e).in_file(path))?;
    read_csv(f, area).map_err(|e| e.in_file(path))
}

/// Line breaks in a field.
fn line_breaks(f: &[u8]) -> usize {
    memchr::memchr_iter(b'\n', f).count()
}

/// A `csv` crate error as ours: the line cap's, or I/O.
fn read_error<R: Read>(e: csv::Error, cap: &LineCap<R>) -> TypesError {
    if let Some(line) = cap.overlong {
        return TypesError::csv_line(line, format!("line longer than {MAX_CSV_LINE_BYTES} bytes"));
    }
    match e.into_kind() {
        csv::ErrorKind::Io(e) => TypesError::io(format!("reading CSV line {}", cap.lines()), e),
        other => TypesError::csv_line(cap.lines().max(1), format!("{other:?}")),
    }
}

/// Where each point field sits in a record, from the header.
#[derive(Debug)]
struct Layout {
    /// Header names as written (trimmed), one per column.
    names: Vec<String>,
    /// Column index of each of [`COLUMNS`], if present.
    at: [Option<usize>; 6],
}

impl Layout {
    fn from_header(line: usize, rec: &csv::ByteRecord) -> Result<Layout, TypesError> {
        let mut names = Vec::with_capacity(rec.len());
        let mut at = [None; 6];
        for (c, raw) in rec.iter().enumerate() {
            let name = std::str::from_utf8(raw)
                .map_err(|_| TypesError::csv_line(line, "header is not valid UTF-8"))?
                .trim()
                .to_string();
            if let Some(k) = COLUMNS.iter().position(|n| name.eq_ignore_ascii_case(n)) {
                if let Some(first) = at[k] {
                    return Err(TypesError::csv(
                        line,
                        c + 1,
                        COLUMNS[k],
                        format!(
                            "column {} appears twice (columns {} and {})",
                            COLUMNS[k],
                            first + 1,
                            c + 1
                        ),
                    ));
                }
                at[k] = Some(c);
            }
            names.push(name);
        }
        let missing: Vec<&str> = [X, Y, RISK]
            .into_iter()
            .filter(|&k| at[k].is_none())
            .map(|k| COLUMNS[k])
            .collect();
        let header = || names.join(",");
        if !missing.is_empty() {
            return Err(TypesError::csv_line(
                line,
                format!(
                    "expected the header to name the {HEADER_RULE}; {:?} lacks {}",
                    header(),
                    missing.join(", ")
                ),
            ));
        }
        if at[VX].is_some() != at[VY].is_some() {
            return Err(TypesError::csv_line(
                line,
                format!(
                    "expected the header to name the {HEADER_RULE}: vx and vy come \
                     together (x,y,risk,class,vx,vy), got {:?}",
                    header()
                ),
            ));
        }
        Ok(Layout { names, at })
    }

    /// Header names of the columns that are not point fields.
    fn ignored(&self) -> Vec<String> {
        (0..self.names.len())
            .filter(|c| !self.at.contains(&Some(*c)))
            .map(|c| self.names[c].clone())
            .collect()
    }

    /// Field `k` of [`COLUMNS`] in `rec` as text (trimmed), with its column.
    fn text<'r>(
        &self,
        line: usize,
        rec: &'r csv::ByteRecord,
        k: usize,
    ) -> Result<Option<(&'r str, usize)>, TypesError> {
        let Some(c) = self.at[k] else {
            return Ok(None);
        };
        let s = std::str::from_utf8(&rec[c])
            .map_err(|_| TypesError::csv(line, c + 1, COLUMNS[k], "not valid UTF-8"))?;
        Ok(Some((s.trim(), c)))
    }

    fn read_row(
        &self,
        line: usize,
        rec: &csv::ByteRecord,
        area: Option<&Area>,
        out: &mut CsvCloud,
        class_index: &mut HashMap<String, u32>,
    ) -> Result<(), TypesError> {
        let n = self.names.len();
        if rec.len() != n {
            return Err(TypesError::csv_line(
                line,
                format!(
                    "expected {n} columns ({}), got {}",
                    self.names.join(","),
                    rec.len()
                ),
            ));
        }
        let mut v = [0.0; 6];
        for k in [X, Y, RISK, VX, VY] {
            if let Some((f, c)) = self.text(line, rec, k)? {
                v[k] = f.parse::<f64>().map_err(|_| {
                    TypesError::csv(line, c + 1, COLUMNS[k], format!("not a number: {f:?}"))
                })?;
            }
        }
        if !v.iter().all(|x| x.is_finite()) {
            out.skipped_non_finite += 1;
            return Ok(());
        }
        if v[RISK] < 0.0 {
            let c = self.at[RISK].unwrap_or(RISK);
            return Err(TypesError::csv(
                line,
                c + 1,
                "risk",
                format!("must be >= 0, got {}", v[RISK]),
            ));
        }
        // the class is checked before the area skips the row: an area only skips
        // rows, it never accepts a row that is an error without it (found by fuzzing)
        let class_name = match self.text(line, rec, CLASS)? {
            Some((name, c)) if name.contains(char::is_control) => {
                return Err(TypesError::csv(
                    line,
                    c + 1,
                    COLUMNS[CLASS],
                    format!("class name {name:?} contains a control character"),
                ));
            }
            Some((name, _)) if !name.is_empty() => Some(name),
            _ => None,
        };
        let pos = DVec2::new(v[X], v[Y]);
        if area.is_some_and(|a| !a.contains(pos)) {
            out.skipped_outside_area += 1;
            return Ok(());
        }
        let class = match class_name {
            Some(name) => {
                let classes = &mut out.cloud.classes;
                *class_index.entry(name.to_string()).or_insert_with(|| {
                    classes.push(name.to_string());
                    (classes.len() - 1) as u32
                })
            }
            None => CloudPoint::NO_CLASS,
        };
        out.cloud.points.push(CloudPoint {
            pos,
            risk: v[RISK],
            class,
            vel: DVec2::new(v[VX], v[VY]),
        });
        Ok(())
    }
}

/// A reader that skips a leading UTF-8 BOM, counts lines and fails on a line
/// longer than [`MAX_CSV_LINE_BYTES`], so the CSV parser never buffers one.
struct LineCap<R> {
    inner: R,
    /// Line breaks seen.
    breaks: usize,
    /// Bytes passed on (after the BOM).
    offset: u64,
    /// Offsets of the line breaks passed on but not yet behind a record asked
    /// about in [`LineCap::line_at`] (the parser reads ahead by its buffer).
    pending: VecDeque<u64>,
    /// Line breaks before the last record asked about.
    behind: usize,
    /// Bytes since the last line break.
    run: usize,
    /// The BOM check is still to do: bytes of the file's start held back.
    head: Option<Vec<u8>>,
    /// The inner reader has ended; the last byte passed on.
    eof: bool,
    last: u8,
    /// The line that went over the cap.
    overlong: Option<usize>,
}

const BOM: &[u8] = b"\xef\xbb\xbf";

impl<R: Read> LineCap<R> {
    fn new(inner: R) -> Self {
        LineCap {
            inner,
            breaks: 0,
            offset: 0,
            pending: VecDeque::new(),
            behind: 0,
            eof: false,
            last: 0,
            run: 0,
            head: Some(Vec::new()),
            overlong: None,
        }
    }

    /// Lines seen so far (a last line without a break counts).
    fn lines(&self) -> usize {
        self.breaks + usize::from(self.run > 0)
    }

    /// The 1-based line of byte `offset` (after the BOM): line breaks before it,
    /// plus one. Offsets must not decrease from call to call.
    fn line_at(&mut self, offset: u64) -> usize {
        while self.pending.front().is_some_and(|&b| b < offset) {
            self.pending.pop_front();
            self.behind += 1;
        }
        self.behind + 1
    }

    /// Notes the line over the cap; the error the parser passes back.
    fn overlong(&mut self) -> io::Error {
        self.overlong = Some(self.breaks + 1);
        io::Error::other("CSV line too long")
    }

    /// Whether `offset` is the last byte of the file and a line break.
    fn at_last_break(&self, offset: u64) -> bool {
        self.eof && self.last == b'\n' && offset + 1 == self.offset
    }

    /// The file's first bytes without a BOM (reads until it knows).
    fn take_head(&mut self, mut head: Vec<u8>) -> io::Result<Vec<u8>> {
        let mut byte = [0u8; 1];
        while head.len() < BOM.len() && BOM.starts_with(&head) {
            if self.inner.read(&mut byte)? == 0 {
                break;
            }
            head.push(byte[0]);
        }
        Ok(if head == BOM { Vec::new() } else { head })
    }
}

impl<R: Read> Read for LineCap<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = match self.head.take() {
            Some(head) => {
                let head = self.take_head(head)?;
                let k = head.len().min(buf.len());
                buf[..k].copy_from_slice(&head[..k]);
                if k < head.len() {
                    self.head = Some(head[k..].to_vec());
                }
                if k > 0 { k } else { self.inner.read(buf)? }
            }
            None => self.inner.read(buf)?,
        };
        self.eof |= n == 0 && !buf.is_empty();
        let chunk = &buf[..n];
        // memchr (SIMD) finds the line breaks; a per-byte loop costs a pass per file.
        let mut start = 0usize;
        for i in memchr::memchr_iter(b'\n', chunk) {
            self.run += i - start;
            if self.run >= MAX_CSV_LINE_BYTES {
                return Err(self.overlong());
            }
            self.pending.push_back(self.offset + i as u64);
            self.breaks += 1;
            self.run = 0;
            start = i + 1;
        }
        self.run += n - start;
        if self.run >= MAX_CSV_LINE_BYTES {
            return Err(self.overlong());
        }
        self.offset += n as u64;
        if let Some(&b) = chunk.last() {
            self.last = b;
        }
        Ok(n)
    }
}

#[cfg(test)]
mod tests;
