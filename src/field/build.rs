//! Building field blocks: from `plan.json` ([`PlanRecord`]), from an in-process plan, or
//! synthetically (tests and benches). Neighbours are recomputed from the cells' corners
//! with the planner's own search ([`crate::plan::graph::face_neighbours`]).

use rayon::prelude::*;

use crate::guidance::primitives::segment_distance;
use crate::rng::SplitMix;

use super::{
    finest_of_point, search_sorted, section, FieldError, FieldHeader, FieldView, Section, CHANNEL,
    FIELD_LEVEL_LIMIT, FIELD_MAGIC, FIELD_VERSION, GOAL, HEADER_BYTES, LOOKUP_BITS, NONE, OPAQUE,
    SECTION_COUNT, START,
};
use crate::plan::graph::{face_neighbours, CellGraph};
use crate::plan::harmonic::lowest_of;
use crate::plan::planner::Plan;
use crate::plan::tree::Tree;
use crate::report::plan_json::PlanRecord;
use crate::space::MAX_DIM;

/// The parts of a field, owned, before they are laid out as a block.
#[derive(Clone, Debug, Default)]
pub struct FieldParts {
    /// C-space dimension d.
    pub dimension: usize,
    /// Maximum level M.
    pub max_level: u8,
    /// Min corners in finest-cell units, `d` per cell, cells in Morton order.
    pub corners: Vec<u32>,
    /// Level per cell.
    pub levels: Vec<u8>,
    /// Transparency per cell (only `<= -1` matters: opaque).
    pub transparency: Vec<f64>,
    /// HF1 per cell.
    pub hf1: Vec<f64>,
    /// HF2 per cell.
    pub hf2: Vec<f64>,
    /// Channel cell ids.
    pub channel: Vec<u32>,
    /// Path vertices, flat.
    pub path: Vec<f64>,
    /// Start configuration.
    pub start: Vec<f64>,
    /// Goal configuration.
    pub goal: Vec<f64>,
}

/// An owned field block, 8-byte aligned. [`FieldBuf::view`] reads it in place, exactly as
/// a shared-memory subscriber reads the published bytes.
#[derive(Clone)]
pub struct FieldBuf {
    words: Vec<u64>,
    bytes: usize,
}

impl std::fmt::Debug for FieldBuf {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FieldBuf")
            .field("bytes", &self.bytes)
            .finish()
    }
}

fn content(cell: usize, message: impl Into<String>) -> FieldError {
    FieldError::Content {
        cell,
        message: message.into(),
    }
}

/// The successor of steepest descent: the lowest neighbour if strictly lower, else [`NONE`].
fn lowest(h: &[f64], nb: &[u32], i: usize) -> u32 {
    match lowest_of(h, nb) {
        Some((j, v)) if v < h[i] => j as u32,
        _ => NONE,
    }
}

/// The cell flags: opaque cells, the channel, the start's and the goal's cell.
fn flags_of(parts: &FieldParts, start_cell: u32, goal_cell: u32) -> Result<Vec<u8>, FieldError> {
    let n = parts.levels.len();
    let mut flags = vec![0u8; n];
    for (i, f) in flags.iter_mut().enumerate() {
        if parts.transparency[i] <= -1.0 {
            *f |= OPAQUE;
        }
    }
    for &c in &parts.channel {
        let c = c as usize;
        if c >= n {
            return Err(content(c, "channel cell id out of range"));
        }
        flags[c] |= CHANNEL;
    }
    flags[start_cell as usize] |= START;
    flags[goal_cell as usize] |= GOAL;
    Ok(flags)
}

/// The coarse lookup table: its level L, and the cell containing the min corner of every
/// level-L cell in Morton order of the level-L cells, then n - 1.
fn lookup_table(corners: &[u32], d: usize, m: u32) -> (u32, Vec<u32>) {
    let n = corners.len() / d;
    let bits_for_n = usize::BITS - n.leading_zeros();
    let lookup_level = (bits_for_n.min(LOOKUP_BITS) / d as u32).min(m);
    let lookup = (0..1usize << (d as u32 * lookup_level))
        .into_par_iter()
        .map(|key| {
            let mut q = [0u32; MAX_DIM];
            let shift = m - lookup_level;
            for bit in 0..lookup_level {
                for (k, qk) in q.iter_mut().enumerate().take(d) {
                    let b = (key >> (bit as usize * d + k)) & 1;
                    *qk |= (b as u32) << (shift + bit);
                }
            }
            search_sorted(corners, d, &q[..d])
        })
        .chain(rayon::iter::once(n as u32 - 1))
        .collect();
    (lookup_level, lookup)
}

/// Checks what [`FieldBuf::from_parts`] needs of `parts`: dimension and levels in range,
/// section lengths, Morton order.
fn check_parts(parts: &FieldParts) -> Result<(), FieldError> {
    let d = parts.dimension;
    let m = parts.max_level as u32;
    if !(1..=MAX_DIM).contains(&d) {
        return Err(FieldError::Header(format!(
            "dimension {d} outside 1..={MAX_DIM}"
        )));
    }
    if m > FIELD_LEVEL_LIMIT {
        return Err(FieldError::Header(format!(
            "max_level {m} above {FIELD_LEVEL_LIMIT}"
        )));
    }
    let n = parts.levels.len();
    if n == 0 || n > (u32::MAX - 1) as usize {
        return Err(FieldError::Header(format!("{n} cells")));
    }
    for (name, len, want) in [
        ("corners", parts.corners.len(), n * d),
        ("transparency", parts.transparency.len(), n),
        ("hf1", parts.hf1.len(), n),
        ("hf2", parts.hf2.len(), n),
        ("start", parts.start.len(), d),
        ("goal", parts.goal.len(), d),
    ] {
        if len != want {
            return Err(content(
                0,
                format!("{name} has {len} values, expected {want}"),
            ));
        }
    }
    if !parts.path.len().is_multiple_of(d) {
        return Err(content(0, "path length is not a multiple of the dimension"));
    }
    if let Some(i) = (0..n).find(|&i| parts.levels[i] as u32 > m) {
        return Err(content(
            i,
            format!("level {} above max_level {m}", parts.levels[i]),
        ));
    }
    // Morton order is what point location relies on; check it before searching.
    if parts.corners[..d].iter().any(|&c| c != 0) {
        return Err(content(0, "the first cell does not start at the origin"));
    }
    if let Some(i) = (1..n).find(|&i| {
        let (a, b) = (
            &parts.corners[(i - 1) * d..i * d],
            &parts.corners[i * d..(i + 1) * d],
        );
        a == b || !crate::field::morton_le(a, b)
    }) {
        return Err(content(
            i,
            "cells are not in strictly increasing Morton (depth-first) order",
        ));
    }
    Ok(())
}

/// Face neighbours of every cell (CSR with u32 offsets, rows sorted), found from the
/// corners by the planner's own search ([`face_neighbours`]), so that the field's
/// adjacency is the cell graph's. Needs [`check_parts`] to have passed.
fn neighbours_of(parts: &FieldParts) -> Result<(Vec<u32>, Vec<u32>), FieldError> {
    let d = parts.dimension;
    let (corners, levels) = (&parts.corners, &parts.levels);
    let faces = face_neighbours(
        levels.len(),
        d,
        parts.max_level,
        |i| {
            let mut base = [0u32; MAX_DIM];
            base[..d].copy_from_slice(&corners[i * d..(i + 1) * d]);
            (base, levels[i])
        },
        |q| {
            let j = search_sorted(corners, d, &q[..d]);
            (j, levels[j as usize])
        },
    );
    if let Some(k) = faces.offsets.iter().position(|&o| o > u32::MAX as usize) {
        return Err(content(
            k.saturating_sub(1),
            "too many neighbours for u32 offsets",
        ));
    }
    let offsets = faces.offsets.iter().map(|&o| o as u32).collect();
    Ok((offsets, faces.neighbours))
}

impl FieldBuf {
    /// The block's bytes (what shared memory publishes).
    pub fn as_bytes(&self) -> &[u8] {
        // SAFETY: `words` owns at least `bytes` initialised bytes (u64 → u8 is always
        // valid), and the slice borrows `self`.
        unsafe { std::slice::from_raw_parts(self.words.as_ptr() as *const u8, self.bytes) }
    }

    fn as_bytes_mut(&mut self) -> &mut [u8] {
        // SAFETY: as in `as_bytes`, with a unique borrow of `self`.
        unsafe { std::slice::from_raw_parts_mut(self.words.as_mut_ptr() as *mut u8, self.bytes) }
    }

    /// Copies a block (e.g. received from shared memory) into an aligned buffer and checks
    /// its header and contents.
    pub fn from_bytes(bytes: &[u8]) -> Result<FieldBuf, FieldError> {
        let mut buf = FieldBuf {
            words: vec![0u64; bytes.len().div_ceil(8)],
            bytes: bytes.len(),
        };
        buf.as_bytes_mut().copy_from_slice(bytes);
        buf.view()?.validate()?;
        Ok(buf)
    }

    /// The view over this block.
    pub fn view(&self) -> Result<FieldView<'_>, FieldError> {
        FieldView::from_bytes(self.as_bytes())
    }

    /// Lays out `parts` as a block: computes face neighbours, flags and the lowest
    /// neighbours of HF1 and HF2, then validates the result.
    pub fn from_parts(parts: &FieldParts) -> Result<FieldBuf, FieldError> {
        check_parts(parts)?;
        let (offsets, neighbours) = neighbours_of(parts)?;
        FieldBuf::lay_out(parts, offsets, neighbours)
    }

    /// [`FieldBuf::from_parts`] with the face neighbours given (CSR: `offsets` of `n + 1`
    /// entries, each row sorted by cell id) instead of searched for.
    fn lay_out(
        parts: &FieldParts,
        offsets: Vec<u32>,
        neighbours: Vec<u32>,
    ) -> Result<FieldBuf, FieldError> {
        let d = parts.dimension;
        let m = parts.max_level as u32;
        let n = parts.levels.len();
        let corners = &parts.corners;
        let levels = &parts.levels;
        let row = |i: usize| &neighbours[offsets[i] as usize..offsets[i + 1] as usize];

        let mut q = [0u32; MAX_DIM];
        finest_of_point(&parts.start, m, &mut q);
        let start_cell = search_sorted(corners, d, &q[..d]);
        finest_of_point(&parts.goal, m, &mut q);
        let goal_cell = search_sorted(corners, d, &q[..d]);

        let flags = flags_of(parts, start_cell, goal_cell)?;

        let next_hf1: Vec<u32> = (0..n)
            .into_par_iter()
            .map(|i| {
                if i == goal_cell as usize {
                    NONE
                } else {
                    lowest(&parts.hf1, row(i), i)
                }
            })
            .collect();
        let next_hf2: Vec<u32> = (0..n)
            .into_par_iter()
            .map(|i| {
                if flags[i] & CHANNEL != 0 {
                    NONE
                } else {
                    lowest(&parts.hf2, row(i), i)
                }
            })
            .collect();

        let (lookup_level, lookup) = lookup_table(corners, d, m);

        let mut endpoints = parts.start.clone();
        endpoints.extend_from_slice(&parts.goal);

        // Layout: header, then each section at the next multiple of 8.
        let lens: [(u64, u64); SECTION_COUNT] = [
            ((n * d) as u64, 4),
            (n as u64, 1),
            (n as u64, 1),
            (n as u64, 8),
            (n as u64, 8),
            ((n + 1) as u64, 4),
            (neighbours.len() as u64, 4),
            (n as u64, 4),
            (n as u64, 4),
            (parts.path.len() as u64, 8),
            (endpoints.len() as u64, 8),
            (lookup.len() as u64, 4),
        ];
        let mut sections = [Section::default(); SECTION_COUNT];
        let mut at = HEADER_BYTES as u64;
        for (s, &(len, size)) in sections.iter_mut().zip(&lens) {
            at = at.div_ceil(8) * 8;
            *s = Section { offset: at, len };
            at += len * size;
        }
        let total = at.div_ceil(8) * 8;
        let header = FieldHeader {
            magic: FIELD_MAGIC,
            version: FIELD_VERSION,
            header_bytes: HEADER_BYTES as u32,
            total_bytes: total,
            dimension: d as u32,
            max_level: m,
            cells: n as u32,
            adjacency: neighbours.len() as u32,
            path_vertices: (parts.path.len() / d) as u32,
            start_cell,
            goal_cell,
            lookup_level,
            sections,
        };
        let mut buf = FieldBuf {
            words: vec![0u64; total as usize / 8],
            bytes: total as usize,
        };
        {
            let bytes = buf.as_bytes_mut();
            // SAFETY: the buffer holds at least HEADER_BYTES bytes; write_unaligned needs
            // no alignment; FieldHeader is plain data.
            unsafe { std::ptr::write_unaligned(bytes.as_mut_ptr() as *mut FieldHeader, header) };
            let put = |bytes: &mut [u8], s: Section, data: &[u8]| {
                bytes[s.offset as usize..s.offset as usize + data.len()].copy_from_slice(data);
            };
            // The sections hold native-endian words: the slices' own bytes.
            // SAFETY: u32 and f64 have no padding and every byte of them is initialised;
            // the byte slices borrow the vectors and cover exactly their elements.
            let u32s = |v: &[u32]| unsafe {
                std::slice::from_raw_parts(v.as_ptr() as *const u8, v.len() * 4)
            };
            let f64s = |v: &[f64]| unsafe {
                std::slice::from_raw_parts(v.as_ptr() as *const u8, v.len() * 8)
            };
            use section::*;
            put(bytes, sections[CORNERS], u32s(corners));
            put(bytes, sections[LEVELS], levels);
            put(bytes, sections[FLAGS], &flags);
            put(bytes, sections[HF1], f64s(&parts.hf1));
            put(bytes, sections[HF2], f64s(&parts.hf2));
            put(bytes, sections[NEIGHBOUR_OFFSETS], u32s(&offsets));
            put(bytes, sections[NEIGHBOURS], u32s(&neighbours));
            put(bytes, sections[NEXT_HF1], u32s(&next_hf1));
            put(bytes, sections[NEXT_HF2], u32s(&next_hf2));
            put(bytes, sections[PATH], f64s(&parts.path));
            put(bytes, sections[ENDPOINTS], f64s(&endpoints));
            put(bytes, sections[LOOKUP], u32s(&lookup));
        }
        buf.view()?.validate()?;
        Ok(buf)
    }

    /// The field of a `plan.json`. Fails when the cells are not a depth-first 2^d-tree
    /// (corners not on the level's grid, ids not in order).
    pub fn from_record(record: &PlanRecord) -> Result<FieldBuf, FieldError> {
        let d = record.dimension;
        let m = record.max_level;
        if !(1..=MAX_DIM).contains(&d) || m as u32 > FIELD_LEVEL_LIMIT {
            return Err(FieldError::Header(format!(
                "plan has dimension {d} and max_level {m}"
            )));
        }
        let scale = (1u64 << m) as f64;
        let mut parts = FieldParts {
            dimension: d,
            max_level: m,
            start: record.start.clone(),
            goal: record.goal.clone(),
            channel: record.channel.clone(),
            ..Default::default()
        };
        for (i, c) in record.cells.iter().enumerate() {
            if c.id != i {
                return Err(content(
                    i,
                    format!("has id {} (cells must be listed by id)", c.id),
                ));
            }
            if c.min.len() != d {
                return Err(content(i, format!("min has {} coordinates", c.min.len())));
            }
            if c.level > m {
                return Err(content(i, format!("level {} above max_level {m}", c.level)));
            }
            for &x in &c.min {
                let u = x * scale;
                if !(u >= 0.0 && u < scale && u.fract() == 0.0) {
                    return Err(content(i, format!("min coordinate {x} is not on the grid")));
                }
                parts.corners.push(u as u32);
            }
            if !(-1.0..=1.0).contains(&c.transparency) {
                return Err(content(
                    i,
                    format!("transparency {} lies outside [-1, 1]", c.transparency),
                ));
            }
            parts.levels.push(c.level);
            parts.transparency.push(c.transparency);
            parts.hf1.push(c.hf1);
            parts.hf2.push(c.hf2);
        }
        for v in &record.path {
            if v.len() != d {
                return Err(content(0, "a path vertex has the wrong dimension"));
            }
            parts.path.extend_from_slice(v);
        }
        FieldBuf::from_parts(&parts)
    }

    /// The field of an in-process plan over `tree` (the planner's tree after planning).
    pub fn from_plan(
        start: &[f64],
        goal: &[f64],
        tree: &Tree,
        plan: &Plan,
    ) -> Result<FieldBuf, FieldError> {
        FieldBuf::from_parts(&parts_of_plan(start, goal, tree, plan))
    }

    /// [`FieldBuf::from_plan`] with the face neighbours taken from the planner's cell graph
    /// of the same tree ([`crate::plan::planner::Planner::graph`]) instead of searched for from
    /// the corners: the same block (tested), without the search that dominates building a
    /// large field (on a 6-d tree of 1.3·10^5 leaves, 140 ms of the 150). The field lists
    /// every face neighbour, so a graph with faces cut as walls ([`CellGraph::cut`]) is
    /// not used: the neighbours are then searched for as by [`FieldBuf::from_plan`].
    pub fn from_plan_with_graph(
        start: &[f64],
        goal: &[f64],
        tree: &Tree,
        graph: &CellGraph,
        plan: &Plan,
    ) -> Result<FieldBuf, FieldError> {
        if graph.has_walls() {
            return FieldBuf::from_plan(start, goal, tree, plan);
        }
        let parts = parts_of_plan(start, goal, tree, plan);
        check_parts(&parts)?;
        let n = parts.levels.len();
        if graph.len() != n {
            return Err(content(
                0,
                format!("the cell graph has {} cells, the tree {n}", graph.len()),
            ));
        }
        let (graph_offsets, graph_neighbours, _) = graph.raw_parts();
        let Ok(offsets) = graph_offsets
            .iter()
            .map(|&o| u32::try_from(o))
            .collect::<Result<Vec<u32>, _>>()
        else {
            return Err(content(0, "too many neighbours for u32 offsets"));
        };
        let mut neighbours = graph_neighbours.to_vec();
        for i in 0..n {
            neighbours[offsets[i] as usize..offsets[i + 1] as usize].sort_unstable();
        }
        FieldBuf::lay_out(&parts, offsets, neighbours)
    }
}

/// The parts of an in-process plan over `tree`.
fn parts_of_plan(start: &[f64], goal: &[f64], tree: &Tree, plan: &Plan) -> FieldParts {
    let d = tree.dimension();
    let m = tree.max_level();
    let n = tree.leaf_count();
    let mut parts = FieldParts {
        dimension: d,
        max_level: m,
        corners: Vec::with_capacity(n * d),
        levels: Vec::with_capacity(n),
        transparency: plan.transparency.clone(),
        hf1: plan.hf1.values.clone(),
        hf2: plan.hf2.values.clone(),
        channel: plan.channel.clone(),
        path: plan.route.path.iter().flatten().copied().collect(),
        start: start.to_vec(),
        goal: goal.to_vec(),
    };
    for id in 0..n {
        let leaf = tree.leaf(id);
        let shift = m - leaf.level;
        parts
            .corners
            .extend(leaf.coords[..d].iter().map(|&c| c << shift));
        parts.levels.push(leaf.level);
    }
    parts
}

/// A synthetic field for tests and benches: a 2^d-tree refined to `fine` near the segment
/// from start to goal and to `coarse` elsewhere (plus random extra splits), HF1 falling
/// towards the goal, the channel the cells along the segment, HF2 falling towards it.
#[derive(Clone, Debug)]
pub struct Synthetic {
    /// Dimension.
    pub dimension: usize,
    /// Level of cells away from the segment.
    pub coarse: u8,
    /// Level of cells near the segment (the maximum level).
    pub fine: u8,
    /// Cells whose centre is within this distance of the segment are refined to `fine`.
    pub band: f64,
    /// Probability that a cell below `fine` is split further anyway.
    pub random_split: f64,
    /// Seed of the random splits.
    pub seed: u64,
    /// Start.
    pub start: Vec<f64>,
    /// Goal.
    pub goal: Vec<f64>,
}

impl Synthetic {
    /// Builds the field.
    pub fn build(&self) -> Result<FieldBuf, FieldError> {
        let d = self.dimension;
        let m = self.fine;
        if !(1..=MAX_DIM).contains(&d) || self.start.len() != d || self.goal.len() != d {
            return Err(FieldError::Header("bad synthetic spec".into()));
        }
        let mut parts = FieldParts {
            dimension: d,
            max_level: m,
            start: self.start.clone(),
            goal: self.goal.clone(),
            path: self.start.iter().chain(&self.goal).copied().collect(),
            ..Default::default()
        };
        let mut rng = SplitMix(self.seed);
        // Depth-first, children in offset order: leaves come out in Morton order.
        let mut stack: Vec<(u8, [u32; MAX_DIM])> = vec![(0, [0; MAX_DIM])];
        let mut centre = vec![0.0; d];
        while let Some((level, coords)) = stack.pop() {
            let s = crate::space::side(level);
            for k in 0..d {
                centre[k] = (coords[k] as f64 + 0.5) * s;
            }
            let dist = segment_distance(&centre, &self.start, &self.goal);
            let reach = self.band + 0.5 * s * (d as f64).sqrt();
            let split = level < m
                && (level < self.coarse || dist <= reach || rng.unit() < self.random_split);
            if split {
                for c in (0..1usize << d).rev() {
                    let mut cc = [0u32; MAX_DIM];
                    for k in 0..d {
                        cc[k] = (coords[k] << 1) | ((c >> k) & 1) as u32;
                    }
                    stack.push((level + 1, cc));
                }
                continue;
            }
            let shift = m - level;
            parts
                .corners
                .extend(coords[..d].iter().map(|&c| c << shift));
            parts.levels.push(level);
            parts.transparency.push(1.0);
            let to_goal: f64 = centre
                .iter()
                .zip(&self.goal)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt();
            parts.hf1.push(-(-4.0 * to_goal).exp());
            let channel = dist <= 0.5 * s;
            if channel {
                parts.channel.push(parts.levels.len() as u32 - 1);
                parts.hf2.push(-1.0);
            } else {
                parts.hf2.push(-0.99 * (-4.0 * dist).exp());
            }
        }
        FieldBuf::from_parts(&parts)
    }
}
