//! The flat field view the haptic loop reads (paper section 4; DESIGN.md "The pipeline"):
//! one contiguous block of bytes — a `#[repr(C)]` [`FieldHeader`] followed by plain arrays
//! — that can live in a shared-memory sample and be read in place by [`FieldView`].
//!
//! # Byte layout (version [`FIELD_VERSION`], native endianness)
//!
//! The block starts with [`FieldHeader`] (248 bytes, 8-byte aligned). Its `sections` table
//! gives, for each array, the byte offset from the start of the block (a multiple of 8)
//! and the number of elements. With `n` cells, `d` dimensions, `a` adjacency entries and
//! `p` path vertices:
//!
//! | index | section | element | count | meaning |
//! |---|---|---|---|---|
//! | 0 | `corners` | u32 | n·d | min corner of cell i in finest-cell units (level M): `corners[i*d + k]` |
//! | 1 | `levels` | u8 | n | level m of cell i (side 2^-m) |
//! | 2 | `flags` | u8 | n | [`CHANNEL`], [`GOAL`], [`START`], [`OPAQUE`] bits |
//! | 3 | `hf1` | f64 | n | HF1 value |
//! | 4 | `hf2` | f64 | n | HF2 value |
//! | 5 | `neighbour_offsets` | u32 | n+1 | CSR row offsets into `neighbours` |
//! | 6 | `neighbours` | u32 | a | face neighbours of each cell (as the cell graph), sorted by id |
//! | 7 | `next_hf1` | u32 | n | neighbour with the lowest HF1 value if strictly lower, else [`NONE`]; [`NONE`] for the goal cell |
//! | 8 | `next_hf2` | u32 | n | the same for HF2; [`NONE`] for channel cells |
//! | 9 | `path` | f64 | p·d | solution path vertices, start to goal |
//! | 10 | `endpoints` | f64 | 2·d | start then goal configuration |
//! | 11 | `lookup` | u32 | 2^(d·L)+1 | per Morton key of a level-L cell (L = `lookup_level`): the cell containing that cell's min corner; entry 2^(d·L) is n−1 |
//!
//! Cells are stored in Morton (Z) order of their min corner, with bit k of each
//! interleaved digit taken from axis k (axis 0 least significant). That is exactly the
//! depth-first leaf order of the planner's 2^d-tree (child bit i = axis i), so cell ids are
//! the planner's leaf ids. Point location is a binary search over `corners` with a
//! Morton comparison that needs no interleaved keys (so it works for any d·M): O(log n),
//! no pointers, nothing but the arrays above. The `lookup` table (at most 2^20 + 1
//! entries) first narrows the search to the cells inside one level-L cell.

pub mod build;

pub use build::{FieldBuf, FieldParts, Synthetic};

use std::fmt;

use crate::space::{finest_of_point, MAX_DIM};

/// Magic bytes at the start of a field block.
pub const FIELD_MAGIC: [u8; 8] = *b"HFGFIELD";
/// Layout version.
pub const FIELD_VERSION: u32 = 1;
/// "No cell": a final cell, or no strictly lower neighbour.
pub const NONE: u32 = u32::MAX;
/// Finest level a field may have (as the planner's `LEVEL_LIMIT`).
pub const FIELD_LEVEL_LIMIT: u32 = 20;
/// How far outside [-1, 0] a field value may lie (round-off of a solve).
pub const VALUE_SLACK: f64 = 1e-9;

/// Flag: the cell belongs to the solution channel (final for HF2, channel guidance).
pub const CHANNEL: u8 = 1;
/// Flag: the cell contains the goal (final for HF1).
pub const GOAL: u8 = 2;
/// Flag: the cell contains the start.
pub const START: u8 = 4;
/// Flag: the cell is opaque (transparency -1).
pub const OPAQUE: u8 = 8;

/// Number of arrays after the header.
pub const SECTION_COUNT: usize = 12;
/// Largest number of key bits of the lookup table (2^20 + 1 entries, 4 MiB).
pub const LOOKUP_BITS: u32 = 20;

/// Section indices into [`FieldHeader::sections`].
pub mod section {
    /// u32 × n·d: min corners in finest-cell units.
    pub const CORNERS: usize = 0;
    /// u8 × n: levels.
    pub const LEVELS: usize = 1;
    /// u8 × n: flags.
    pub const FLAGS: usize = 2;
    /// f64 × n: HF1.
    pub const HF1: usize = 3;
    /// f64 × n: HF2.
    pub const HF2: usize = 4;
    /// u32 × (n+1): CSR offsets.
    pub const NEIGHBOUR_OFFSETS: usize = 5;
    /// u32 × a: neighbour ids.
    pub const NEIGHBOURS: usize = 6;
    /// u32 × n: lowest HF1 neighbour.
    pub const NEXT_HF1: usize = 7;
    /// u32 × n: lowest HF2 neighbour.
    pub const NEXT_HF2: usize = 8;
    /// f64 × p·d: path vertices.
    pub const PATH: usize = 9;
    /// f64 × 2·d: start, goal.
    pub const ENDPOINTS: usize = 10;
    /// u32 × (2^(d·L) + 1): coarse lookup.
    pub const LOOKUP: usize = 11;
}

/// Where one array lies in the block.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Section {
    /// Byte offset from the start of the block (multiple of 8).
    pub offset: u64,
    /// Number of elements.
    pub len: u64,
}

/// The fixed-size head of a field block.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FieldHeader {
    /// [`FIELD_MAGIC`].
    pub magic: [u8; 8],
    /// [`FIELD_VERSION`].
    pub version: u32,
    /// `size_of::<FieldHeader>()`.
    pub header_bytes: u32,
    /// Bytes of the whole block, header included.
    pub total_bytes: u64,
    /// C-space dimension d.
    pub dimension: u32,
    /// Maximum level M.
    pub max_level: u32,
    /// Number of cells n.
    pub cells: u32,
    /// Number of adjacency entries (twice the neighbour pairs).
    pub adjacency: u32,
    /// Number of path vertices.
    pub path_vertices: u32,
    /// Cell containing the start.
    pub start_cell: u32,
    /// Cell containing the goal.
    pub goal_cell: u32,
    /// Level L of the lookup table (L·d ≤ [`LOOKUP_BITS`], L ≤ M).
    pub lookup_level: u32,
    /// The arrays, indexed by [`section`].
    pub sections: [Section; SECTION_COUNT],
}

/// Bytes of the header.
pub const HEADER_BYTES: usize = std::mem::size_of::<FieldHeader>();
const _: () = assert!(HEADER_BYTES == 248 && std::mem::align_of::<FieldHeader>() == 8);

/// Why a field block or its parts were rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FieldError {
    /// The block is too short, misaligned, or its header is not a field header.
    #[error("not a field block: {0}")]
    Header(String),
    /// An array does not fit the block or has the wrong length.
    #[error("field section {section} is malformed: {message}")]
    Section {
        /// Section index.
        section: usize,
        /// What is wrong.
        message: String,
    },
    /// The contents are inconsistent (found by `validate` or while building).
    #[error("field is inconsistent at cell {cell}: {message}")]
    Content {
        /// Cell id (or 0 when not about one cell).
        cell: usize,
        /// What is wrong.
        message: String,
    },
}

/// Whether the most significant set bit of `x` is below that of `y`.
#[inline(always)]
fn less_msb(x: u32, y: u32) -> bool {
    x < y && x < (x ^ y)
}

/// Whether corner `a` comes before or equals corner `b` in Morton order (axis 0 the least
/// significant bit of each interleaved digit). Chan's trick: the axis whose coordinates
/// differ in the highest bit decides; at equal bits the higher axis wins.
#[inline(always)]
pub fn morton_le(a: &[u32], b: &[u32]) -> bool {
    let mut j = 0;
    let mut x = 0u32;
    for k in 0..a.len().min(b.len()) {
        let y = a[k] ^ b[k];
        if !less_msb(y, x) {
            j = k;
            x = y;
        }
    }
    a.get(j) <= b.get(j)
}

/// The cell whose Morton range contains finest cell `q`: the last cell whose corner is
/// not after `q`. `corners` must be Morton-sorted with the first corner at the origin.
#[inline]
pub fn search_sorted(corners: &[u32], d: usize, q: &[u32]) -> u32 {
    let n = corners.len().checked_div(d).unwrap_or(0);
    let (mut lo, mut hi) = (0usize, n);
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if morton_le(&corners[mid * d..mid * d + d], q) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo as u32
}

/// A field block read in place: the header and typed slices into the bytes.
#[derive(Clone, Copy)]
pub struct FieldView<'a> {
    header: FieldHeader,
    bytes: &'a [u8],
    corners: &'a [u32],
    levels: &'a [u8],
    flags: &'a [u8],
    hf1: &'a [f64],
    hf2: &'a [f64],
    neighbour_offsets: &'a [u32],
    neighbours: &'a [u32],
    next_hf1: &'a [u32],
    next_hf2: &'a [u32],
    path: &'a [f64],
    endpoints: &'a [f64],
    lookup: &'a [u32],
}

impl fmt::Debug for FieldView<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FieldView")
            .field("dimension", &self.header.dimension)
            .field("max_level", &self.header.max_level)
            .field("cells", &self.header.cells)
            .field("bytes", &self.bytes.len())
            .finish()
    }
}

/// Plain element types that may be viewed in place (every bit pattern valid).
trait Plain: Copy {}
impl Plain for u8 {}
impl Plain for u32 {}
impl Plain for f64 {}

fn cast<T: Plain>(bytes: &[u8], s: Section, index: usize) -> Result<&[T], FieldError> {
    let size = std::mem::size_of::<T>() as u64;
    let bad = |message: String| FieldError::Section {
        section: index,
        message,
    };
    if !s.offset.is_multiple_of(8) {
        return Err(bad(format!("offset {} is not a multiple of 8", s.offset)));
    }
    let end = s
        .len
        .checked_mul(size)
        .and_then(|b| b.checked_add(s.offset))
        .ok_or_else(|| bad("length overflows".into()))?;
    if end > bytes.len() as u64 || s.offset < HEADER_BYTES as u64 {
        return Err(bad(format!(
            "bytes {}..{end} lie outside the block's {} bytes (after the header)",
            s.offset,
            bytes.len()
        )));
    }
    let start = &bytes[s.offset as usize..end as usize];
    if !(start.as_ptr() as usize).is_multiple_of(std::mem::align_of::<T>()) {
        return Err(bad("misaligned".into()));
    }
    // SAFETY: the range lies inside `bytes` (checked above), is aligned for T (checked),
    // T is a plain number type for which every bit pattern is valid, and the slice
    // borrows `bytes` so it cannot outlive it.
    Ok(unsafe { std::slice::from_raw_parts(start.as_ptr() as *const T, s.len as usize) })
}

impl<'a> FieldView<'a> {
    /// Views a field block in place. Checks the header and that every section fits and
    /// has the length the header implies (O(1)); [`FieldView::validate`] checks contents.
    /// The block must start at an 8-byte aligned address.
    pub fn from_bytes(bytes: &'a [u8]) -> Result<FieldView<'a>, FieldError> {
        let head = |m: String| FieldError::Header(m);
        if bytes.len() < HEADER_BYTES {
            return Err(head(format!(
                "{} bytes, shorter than the {HEADER_BYTES}-byte header",
                bytes.len()
            )));
        }
        if !(bytes.as_ptr() as usize).is_multiple_of(8) {
            return Err(head("the block is not 8-byte aligned".into()));
        }
        // SAFETY: at least HEADER_BYTES bytes are readable; FieldHeader is repr(C) plain
        // data (integers and byte arrays) for which every bit pattern is valid;
        // read_unaligned needs no alignment.
        let header: FieldHeader =
            unsafe { std::ptr::read_unaligned(bytes.as_ptr() as *const FieldHeader) };
        if header.magic != FIELD_MAGIC {
            return Err(head("wrong magic bytes".into()));
        }
        if header.version != FIELD_VERSION {
            return Err(head(format!(
                "layout version {} (this build reads {FIELD_VERSION})",
                header.version
            )));
        }
        if header.header_bytes as usize != HEADER_BYTES {
            return Err(head(format!(
                "header of {} bytes (expected {HEADER_BYTES})",
                header.header_bytes
            )));
        }
        if header.total_bytes > bytes.len() as u64 {
            return Err(head(format!(
                "header says {} bytes but the block has {}",
                header.total_bytes,
                bytes.len()
            )));
        }
        let d = header.dimension as u64;
        if !(1..=MAX_DIM as u64).contains(&d) {
            return Err(head(format!("dimension {d} outside 1..={MAX_DIM}")));
        }
        if header.max_level > FIELD_LEVEL_LIMIT {
            return Err(head(format!(
                "max_level {} above {FIELD_LEVEL_LIMIT}",
                header.max_level
            )));
        }
        let n = header.cells as u64;
        if n == 0 {
            return Err(head("no cells".into()));
        }
        if header.start_cell as u64 >= n || header.goal_cell as u64 >= n {
            return Err(head("start or goal cell out of range".into()));
        }
        if header.lookup_level > header.max_level
            || d * header.lookup_level as u64 > LOOKUP_BITS as u64
        {
            return Err(head(format!(
                "lookup level {} too deep",
                header.lookup_level
            )));
        }
        let p = header.path_vertices as u64;
        let expected = [
            n * d,
            n,
            n,
            n,
            n,
            n + 1,
            header.adjacency as u64,
            n,
            n,
            p * d,
            2 * d,
            (1u64 << (d * header.lookup_level as u64)) + 1,
        ];
        for (k, (&s, &want)) in header.sections.iter().zip(&expected).enumerate() {
            if s.len != want {
                return Err(FieldError::Section {
                    section: k,
                    message: format!("holds {} elements, the header implies {want}", s.len),
                });
            }
        }
        let bytes = &bytes[..header.total_bytes as usize];
        let s = header.sections;
        use section::*;
        Ok(FieldView {
            header,
            bytes,
            corners: cast(bytes, s[CORNERS], CORNERS)?,
            levels: cast(bytes, s[LEVELS], LEVELS)?,
            flags: cast(bytes, s[FLAGS], FLAGS)?,
            hf1: cast(bytes, s[HF1], HF1)?,
            hf2: cast(bytes, s[HF2], HF2)?,
            neighbour_offsets: cast(bytes, s[NEIGHBOUR_OFFSETS], NEIGHBOUR_OFFSETS)?,
            neighbours: cast(bytes, s[NEIGHBOURS], NEIGHBOURS)?,
            next_hf1: cast(bytes, s[NEXT_HF1], NEXT_HF1)?,
            next_hf2: cast(bytes, s[NEXT_HF2], NEXT_HF2)?,
            path: cast(bytes, s[PATH], PATH)?,
            endpoints: cast(bytes, s[ENDPOINTS], ENDPOINTS)?,
            lookup: cast(bytes, s[LOOKUP], LOOKUP)?,
        })
    }

    /// The header.
    pub fn header(&self) -> &FieldHeader {
        &self.header
    }

    /// The whole block (what shared memory publishes).
    pub fn as_bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// C-space dimension d.
    #[inline]
    pub fn dimension(&self) -> usize {
        self.header.dimension as usize
    }

    /// Maximum level M.
    #[inline]
    pub fn max_level(&self) -> u32 {
        self.header.max_level
    }

    /// Number of cells.
    #[inline]
    pub fn len(&self) -> usize {
        self.levels.len()
    }

    /// Whether there are no cells (never, for a view that was accepted).
    pub fn is_empty(&self) -> bool {
        self.levels.is_empty()
    }

    /// Min corner of cell `i` in finest-cell units.
    #[inline]
    pub fn corner(&self, i: usize) -> &'a [u32] {
        let d = self.dimension();
        self.corners.get(i * d..i * d + d).unwrap_or(&[])
    }

    /// Level of cell `i`.
    #[inline]
    pub fn level(&self, i: usize) -> u8 {
        self.levels.get(i).copied().unwrap_or(0)
    }

    /// Side length of cell `i` (2^-m).
    #[inline]
    pub fn side(&self, i: usize) -> f64 {
        crate::space::side(self.level(i).min(FIELD_LEVEL_LIMIT as u8))
    }

    /// Flags of cell `i`.
    #[inline]
    pub fn flags(&self, i: usize) -> u8 {
        self.flags.get(i).copied().unwrap_or(0)
    }

    /// HF1 values.
    pub fn hf1(&self) -> &'a [f64] {
        self.hf1
    }

    /// HF2 values.
    pub fn hf2(&self) -> &'a [f64] {
        self.hf2
    }

    /// Lowest-HF1 neighbour of every cell ([`NONE`] where final or none lower).
    pub fn next_hf1(&self) -> &'a [u32] {
        self.next_hf1
    }

    /// Lowest-HF2 neighbour of every cell.
    pub fn next_hf2(&self) -> &'a [u32] {
        self.next_hf2
    }

    /// Face neighbours of cell `i`.
    #[inline]
    pub fn neighbours(&self, i: usize) -> &'a [u32] {
        let o = self.neighbour_offsets;
        match (o.get(i), o.get(i + 1)) {
            (Some(&a), Some(&b)) if a <= b => self.neighbours.get(a as usize..b as usize),
            _ => None,
        }
        .unwrap_or(&[])
    }

    /// Path vertices, flat (`d` per vertex).
    pub fn path(&self) -> &'a [f64] {
        self.path
    }

    /// Number of path vertices.
    pub fn path_vertices(&self) -> usize {
        self.path.len() / self.dimension()
    }

    /// Start configuration.
    pub fn start(&self) -> &'a [f64] {
        &self.endpoints[..self.dimension()]
    }

    /// Goal configuration.
    pub fn goal(&self) -> &'a [f64] {
        &self.endpoints[self.dimension()..]
    }

    /// Cell containing the goal.
    pub fn goal_cell(&self) -> u32 {
        self.header.goal_cell
    }

    /// Cell containing the start.
    pub fn start_cell(&self) -> u32 {
        self.header.start_cell
    }

    /// Centre of cell `i` in unit-cube coordinates, written to `out[..d]`.
    #[inline]
    pub fn center(&self, i: usize, out: &mut [f64; MAX_DIM]) {
        let m = self.max_level();
        let inv = 1.0 / (1u64 << m) as f64;
        let half = 0.5 * self.side(i);
        for (k, &c) in self.corner(i).iter().enumerate() {
            out[k] = c as f64 * inv + half;
        }
    }

    /// Whether finest cell `q` lies in cell `i`.
    #[inline]
    pub fn cell_contains(&self, i: usize, q: &[u32]) -> bool {
        let m = self.max_level();
        let level = self.level(i) as u32;
        if level > m {
            return false;
        }
        let span = 1u64 << (m - level);
        let c = self.corner(i);
        !c.is_empty()
            && c.iter()
                .zip(q)
                .all(|(&lo, &x)| lo as u64 <= x as u64 && (x as u64) < lo as u64 + span)
    }

    /// Whether `q` lies within one own side of cell `i` (where its neighbours are worth
    /// trying before a search).
    #[inline]
    fn near_cell(&self, i: usize, q: &[u32]) -> bool {
        let m = self.max_level();
        let span = 1i64 << (m - (self.level(i) as u32).min(m));
        self.corner(i)
            .iter()
            .zip(q)
            .all(|(&lo, &x)| (x as i64) >= lo as i64 - span && (x as i64) < lo as i64 + 2 * span)
    }

    /// Id of the cell containing point `x` (clamped into the cube): binary search in
    /// Morton order, O(log n).
    #[inline]
    pub fn locate(&self, x: &[f64]) -> u32 {
        let mut q = [0u32; MAX_DIM];
        finest_of_point(x, self.max_level(), &mut q);
        self.search(&q[..self.dimension()])
    }

    /// The cell containing finest cell `q`: the lookup table, then a binary search.
    #[inline]
    pub fn search(&self, q: &[u32]) -> u32 {
        let d = self.dimension();
        let (mut lo, mut hi) = self.lookup_range(q);
        while hi - lo > 1 {
            let mid = lo + (hi - lo) / 2;
            match self.corners.get(mid * d..mid * d + d) {
                Some(c) if morton_le(c, q) => lo = mid,
                _ => hi = mid,
            }
        }
        lo as u32
    }

    /// The range of cells (lo inclusive, hi exclusive) that can contain `q`.
    #[inline]
    fn lookup_range(&self, q: &[u32]) -> (usize, usize) {
        let n = self.len();
        let l = self.header.lookup_level;
        let shift = self.max_level() - l;
        let mut key = 0usize;
        for bit in (0..l).rev() {
            for &c in q.iter().rev() {
                key = (key << 1) | ((c >> (shift + bit)) & 1) as usize;
            }
        }
        match (self.lookup.get(key), self.lookup.get(key + 1)) {
            (Some(&a), Some(&b)) if a <= b && (b as usize) < n => (a as usize, b as usize + 1),
            _ => (0, n),
        }
    }

    /// Like [`FieldView::locate`], trying `hint` and its face neighbours first: a HIP that
    /// moves continuously is found in O(d) or O(d · neighbours).
    #[inline]
    pub fn locate_near(&self, x: &[f64], hint: u32) -> u32 {
        let d = self.dimension();
        let mut q = [0u32; MAX_DIM];
        finest_of_point(x, self.max_level(), &mut q);
        let q = &q[..d];
        let h = hint as usize;
        if h < self.len() {
            if self.cell_contains(h, q) {
                return hint;
            }
            let nb = self.neighbours(h);
            if nb.len() <= 4 * d + 8 && self.near_cell(h, q) {
                for &j in nb {
                    if self.cell_contains(j as usize, q) {
                        return j;
                    }
                }
            }
        }
        self.search(q)
    }

    /// Checks the contents: cells tile the cube in Morton order, levels and ids in range,
    /// values finite and within [-1, 0], neighbour lists symmetric, next cells strictly
    /// lower, path and endpoints finite and in the unit cube. O(n + a).
    pub fn validate(&self) -> Result<(), FieldError> {
        let n = self.len();
        let d = self.dimension();
        let m = self.max_level();
        let bad = |cell: usize, message: String| Err(FieldError::Content { cell, message });
        if self.corner(0).iter().any(|&c| c != 0) {
            return bad(0, "the first cell does not start at the origin".into());
        }
        let mut volume = 0.0f64;
        for i in 0..n {
            let level = self.levels[i] as u32;
            if level > m {
                return bad(i, format!("level {level} above max_level {m}"));
            }
            let span = 1u64 << (m - level);
            for &c in self.corner(i) {
                if !(c as u64).is_multiple_of(span) || c as u64 + span > 1u64 << m {
                    return bad(i, format!("corner {c} is not aligned to level {level}"));
                }
            }
            volume += 2f64.powi(-(d as i32) * level as i32);
            if i + 1 < n {
                let (a, b) = (self.corner(i), self.corner(i + 1));
                if a == b || !morton_le(a, b) {
                    return bad(
                        i + 1,
                        "cells are not in strictly increasing Morton order".into(),
                    );
                }
                if self.cell_contains(i, b) {
                    return bad(i + 1, format!("overlaps cell {i}"));
                }
            }
            for (name, v) in [("HF1", self.hf1[i]), ("HF2", self.hf2[i])] {
                if !v.is_finite() {
                    return bad(i, format!("{name} value {v} is not finite"));
                }
                // A harmonic field lies between its boundary values -1 and 0 (the
                // maximum principle), up to the solver's round-off.
                if !(-1.0 - VALUE_SLACK..=VALUE_SLACK).contains(&v) {
                    return bad(i, format!("{name} value {v} lies outside [-1, 0]"));
                }
            }
        }
        if (volume - 1.0).abs() > 1e-9 {
            return bad(0, format!("cells cover volume {volume}, not 1"));
        }
        let o = self.neighbour_offsets;
        if o[0] != 0 || o[n] as usize != self.neighbours.len() {
            return bad(0, "neighbour offsets do not span the neighbour list".into());
        }
        for i in 0..n {
            if o[i] > o[i + 1] {
                return bad(i, "neighbour offsets decrease".into());
            }
            for &j in self.neighbours(i) {
                if j as usize >= n || j as usize == i {
                    return bad(i, format!("neighbour {j} out of range"));
                }
                if !self.neighbours(j as usize).contains(&(i as u32)) {
                    return bad(i, format!("neighbour {j} does not list it back"));
                }
            }
            for (name, next, h) in [
                ("HF1", self.next_hf1[i], self.hf1),
                ("HF2", self.next_hf2[i], self.hf2),
            ] {
                if next == NONE {
                    continue;
                }
                if !self.neighbours(i).contains(&next) {
                    return bad(i, format!("{name} next cell {next} is not a neighbour"));
                }
                if !(h[next as usize] < h[i]) {
                    return bad(i, format!("{name} next cell {next} is not lower"));
                }
            }
        }
        if let Some(k) = (1..self.lookup.len()).find(|&k| self.lookup[k - 1] > self.lookup[k]) {
            return bad(
                self.lookup[k] as usize,
                format!("lookup table decreases at {k}"),
            );
        }
        if self.lookup.last().copied() != Some(n as u32 - 1) {
            return bad(0, "lookup table does not end at the last cell".into());
        }
        if let Some(x) = self
            .path
            .iter()
            .chain(self.endpoints)
            .find(|x| !x.is_finite())
        {
            return bad(0, format!("path or endpoint coordinate {x} is not finite"));
        }
        // Path guidance pulls towards the path: a vertex outside the cube would pull the
        // device out of C-space.
        if let Some(x) = self
            .path
            .iter()
            .chain(self.endpoints)
            .find(|x| !(0.0..=1.0).contains(*x))
        {
            return bad(
                0,
                format!("path or endpoint coordinate {x} lies outside the unit cube [0, 1]"),
            );
        }
        Ok(())
    }
}
