//! The cell graph: face neighbours of the leaves across levels, with the border weights of
//! eq. 5, `w_ij = 2^((d-1)(M - max(m_i, m_j)))` — the size of the shared border measured in
//! M-cells.
//!
//! Each leaf looks across each of its 2d faces for a neighbour of equal or larger size
//! (the leaf containing the first finest cell beyond the face); smaller neighbours find it
//! from their side. Every pair is thus found exactly once, without a hash map
//! ([`face_neighbours`], which the field layout uses too).
//!
//! A face that geometry certified in collision can be cut ([`CellGraph::cut`]): it leaves
//! both rows and counts, like the cube's boundary, as a neighbour fixed at U_H.

use rayon::prelude::*;

use crate::plan::rows::{row_chunks, split_entries};
use crate::plan::tree::Tree;
use crate::space::MAX_DIM;

/// Symmetric adjacency of the leaves, stored row by row (CSR), neighbours sorted by id.
#[derive(Clone, Debug, Default)]
pub struct CellGraph {
    offsets: Vec<usize>,
    neighbours: Vec<u32>,
    weights: Vec<f64>,
    /// Per cell: summed eq. 5 weight of its faces on the boundary of the unit cube.
    boundary: Vec<f64>,
    /// Per cell: summed eq. 5 weight of its faces cut as walls ([`CellGraph::cut`]).
    walls: Vec<f64>,
}

impl CellGraph {
    /// Finds the face neighbours of every leaf of `tree` (leaf ids must be current).
    pub fn build(tree: &Tree) -> Self {
        let d = tree.dimension();
        let m_max = tree.max_level();
        let n = tree.leaf_count();
        let FaceAdjacency {
            offsets,
            neighbours,
            boundary_faces,
        } = face_neighbours(
            n,
            d,
            m_max,
            |i| {
                let leaf = tree.leaf(i);
                let mut base = [0u32; MAX_DIM];
                for a in 0..d {
                    base[a] = leaf.coords[a] << (m_max - leaf.level);
                }
                (base, leaf.level)
            },
            |q| {
                let node = tree.locate_finest(q);
                (
                    tree.leaf_id_of_node(node),
                    tree.nodes()[node as usize].level,
                )
            },
        );
        let level = |i: usize| tree.leaf(i).level;
        let mut weights = vec![0.0; neighbours.len()];
        let chunks = row_chunks(n, ROWS_PER_JOB);
        let parts = split_entries(&mut weights, &offsets, &chunks);
        chunks.par_iter().zip(parts).for_each(|(rows, w)| {
            let mut at = 0;
            for i in rows.clone() {
                for &j in &neighbours[offsets[i]..offsets[i + 1]] {
                    w[at] = border_weight(d, m_max, level(i).max(level(j as usize)));
                    at += 1;
                }
            }
        });
        let boundary: Vec<f64> = boundary_faces
            .par_iter()
            .enumerate()
            .map(|(i, &count)| count as f64 * border_weight(d, m_max, level(i)))
            .collect();
        CellGraph {
            offsets,
            neighbours,
            weights,
            walls: vec![0.0; boundary.len()],
            boundary,
        }
    }

    /// The graph of `tree` after some of the leaves this graph was built for were split
    /// (`old_leaves`: the leaf node of each of this graph's cells, by id). Only the rows of
    /// the new cells and of the old neighbours of split cells are searched in the tree
    /// again ([`full_row`]); every other row is the old one renumbered: depth-first
    /// numbering keeps the surviving leaves in order, so those rows stay sorted, and a cell
    /// none of whose neighbours split has the same neighbours as before. Equals
    /// [`CellGraph::build`] (tested) but for the walls: `walls` lists the pairs of tree
    /// nodes (smaller first, sorted) whose faces have been cut ([`CellGraph::cut`]); the
    /// face between two leaves listed there stays cut, and a cell whose wall partner split
    /// is searched again (the partner's children are its neighbours now). Also returns,
    /// per new cell, the old cell it lies in.
    pub fn update(
        &self,
        old_leaves: &[u32],
        tree: &Tree,
        walls: &[(u32, u32)],
    ) -> (CellGraph, Vec<u32>) {
        let n = tree.leaf_count();
        let new_of_old: Vec<u32> = old_leaves
            .iter()
            .map(|&v| match tree.nodes()[v as usize].is_leaf() {
                true => tree.leaf_id_of_node(v),
                false => u32::MAX,
            })
            .collect();
        let origin = origins(old_leaves, tree);
        let mut fresh: Vec<bool> = origin
            .iter()
            .map(|&o| new_of_old[o as usize] == u32::MAX)
            .collect();
        let is_leaf = |v: u32| tree.nodes()[v as usize].is_leaf();
        let mut walled = vec![false; tree.nodes().len()];
        for &(a, b) in walls {
            match (is_leaf(a), is_leaf(b)) {
                (true, true) => (walled[a as usize], walled[b as usize]) = (true, true),
                (true, false) => fresh[tree.leaf_id_of_node(a) as usize] = true,
                (false, true) => fresh[tree.leaf_id_of_node(b) as usize] = true,
                (false, false) => {}
            }
        }
        for (o, _) in new_of_old
            .iter()
            .enumerate()
            .filter(|(_, &j)| j == u32::MAX)
        {
            for &k in self.neighbours(o).0 {
                if let Some(&j) = new_of_old.get(k as usize).filter(|&&j| j != u32::MAX) {
                    fresh[j as usize] = true;
                }
            }
        }
        let fresh_ids: Vec<usize> = (0..n).filter(|&j| fresh[j]).collect();
        // The fresh rows without the faces that stay cut, and the weight those take.
        let leaves = tree.leaf_nodes();
        let rows: Vec<FreshRow> = fresh_ids
            .par_iter()
            .map(|&j| {
                let (mut row, b) = full_row(tree, j);
                let mut cut = 0.0;
                let a = leaves[j];
                if walled[a as usize] {
                    row.retain(|&(k, wk)| {
                        let c = leaves[k as usize];
                        let wall = walled[c as usize]
                            && walls.binary_search(&(a.min(c), a.max(c))).is_ok();
                        if wall {
                            cut += wk;
                        }
                        !wall
                    });
                }
                (row, b, cut)
            })
            .collect();
        let mut slot = vec![u32::MAX; n];
        for (k, &j) in fresh_ids.iter().enumerate() {
            slot[j] = k as u32;
        }
        let mut offsets = Vec::with_capacity(n + 1);
        offsets.push(0);
        let mut boundary = Vec::with_capacity(n);
        let mut wall_weight = Vec::with_capacity(n);
        for j in 0..n {
            let len = if fresh[j] {
                let (row, b, cut) = &rows[slot[j] as usize];
                boundary.push(*b);
                wall_weight.push(*cut);
                row.len()
            } else {
                let o = origin[j] as usize;
                boundary.push(self.boundary[o]);
                wall_weight.push(self.walls[o]);
                self.offsets[o + 1] - self.offsets[o]
            };
            offsets.push(offsets[j] + len);
        }
        let mut neighbours = vec![0u32; offsets[n]];
        let mut weights = vec![0.0; offsets[n]];
        let chunks = row_chunks(n, ROWS_PER_JOB);
        let parts_n = split_entries(&mut neighbours, &offsets, &chunks);
        let parts_w = split_entries(&mut weights, &offsets, &chunks);
        let jobs = chunks.par_iter().zip(parts_n).zip(parts_w);
        jobs.for_each(|((range, nb), w)| {
            let mut at = 0;
            for j in range.clone() {
                if fresh[j] {
                    for &(k, wk) in &rows[slot[j] as usize].0 {
                        (nb[at], w[at]) = (k, wk);
                        at += 1;
                    }
                } else {
                    let (old_nb, old_w) = self.neighbours(origin[j] as usize);
                    for (&k, &wk) in old_nb.iter().zip(old_w) {
                        (nb[at], w[at]) = (new_of_old[k as usize], wk);
                        at += 1;
                    }
                }
            }
        });
        let graph = CellGraph {
            offsets,
            neighbours,
            weights,
            walls: wall_weight,
            boundary,
        };
        (graph, origin)
    }

    /// Number of cells.
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// Whether the graph has no cells.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Number of stored (directed) adjacencies: twice the number of neighbour pairs.
    pub fn adjacency_count(&self) -> usize {
        self.neighbours.len()
    }

    /// Neighbours of cell `i` and the border weights to them.
    pub fn neighbours(&self, i: usize) -> (&[u32], &[f64]) {
        let (a, b) = (self.offsets[i], self.offsets[i + 1]);
        (&self.neighbours[a..b], &self.weights[a..b])
    }

    /// Summed eq. 5 weight of the faces of cell `i` that lie on the cube's boundary.
    pub fn boundary_weight(&self, i: usize) -> f64 {
        self.boundary[i]
    }

    /// Summed eq. 5 weight of the faces of cell `i` cut as walls.
    pub fn wall_weight(&self, i: usize) -> f64 {
        self.walls[i]
    }

    /// Whether any face was cut as a wall: the rows then lack those face neighbours.
    pub fn has_walls(&self) -> bool {
        self.walls.iter().any(|&w| w > 0.0)
    }

    /// Cuts the faces between neighbours `i`, `j` of the cells `rows` (sorted) for which
    /// `is_wall(i, j)` holds (it must be symmetric, and both cells of a wall must be in
    /// `rows`; the other rows are not looked at): each leaves both rows, and its weight
    /// counts from then on as a face of each cell fixed at U_H, as a neighbouring obstacle
    /// cell's would. A face every configuration of which collides is crossed by no free
    /// path, so the field must not conduct through it, however large the cells on either
    /// side are. Each row is decided on its own, so a row that lost a face earlier is left
    /// as it is.
    pub fn cut(&mut self, rows: &[u32], is_wall: impl Fn(usize, usize) -> bool + Sync) {
        let n = self.len();
        let cut: Vec<f64> = rows
            .par_iter()
            .map(|&i| {
                let i = i as usize;
                let (nb, w) = self.neighbours(i);
                nb.iter()
                    .zip(w)
                    .filter(|(&j, _)| is_wall(i, j as usize))
                    .map(|(_, &wj)| wj)
                    .sum()
            })
            .collect();
        // In place: each row's kept entries move left by what the rows before lost, the
        // runs of rows between the cut ones in one move each.
        let old = self.offsets.clone();
        let mut shift = 0;
        let mut moved_to = 0;
        let mut shifts: Vec<(usize, usize)> = Vec::new();
        for (&r, &c) in rows.iter().zip(&cut) {
            let r = r as usize;
            if c == 0.0 {
                continue;
            }
            if shift > 0 {
                self.neighbours
                    .copy_within(old[moved_to]..old[r], old[moved_to] - shift);
                self.weights
                    .copy_within(old[moved_to]..old[r], old[moved_to] - shift);
            }
            let mut at = old[r] - shift;
            for e in old[r]..old[r + 1] {
                let j = self.neighbours[e];
                if !is_wall(r, j as usize) {
                    self.neighbours[at] = j;
                    self.weights[at] = self.weights[e];
                    at += 1;
                }
            }
            shift = old[r + 1] - at;
            shifts.push((r + 1, shift));
            moved_to = r + 1;
            self.walls[r] += c;
        }
        self.neighbours
            .copy_within(old[moved_to]..old[n], old[moved_to] - shift);
        self.weights
            .copy_within(old[moved_to]..old[n], old[moved_to] - shift);
        self.neighbours.truncate(old[n] - shift);
        self.weights.truncate(old[n] - shift);
        // offsets[k] loses the entries cut from rows before k.
        let mut by = 0;
        let mut next = shifts.iter().peekable();
        for (k, o) in self.offsets.iter_mut().enumerate() {
            while let Some(&&(from, s)) = next.peek() {
                if from > k {
                    break;
                }
                by = s;
                next.next();
            }
            *o -= by;
        }
    }

    /// Row offsets (CSR), neighbour ids and weights as flat arrays.
    pub fn raw_parts(&self) -> (&[usize], &[u32], &[f64]) {
        (&self.offsets, &self.neighbours, &self.weights)
    }
}

/// A row searched again by [`CellGraph::update`]: its neighbours and weights, its
/// boundary weight and its wall weight.
type FreshRow = (Vec<(u32, f64)>, f64, f64);

/// Rows per parallel job when the graph's arrays are written.
const ROWS_PER_JOB: usize = 4096;

/// Face adjacency of the cells of a 2^d-tree (CSR, rows sorted by id).
#[derive(Clone, Debug, Default)]
pub struct FaceAdjacency {
    /// Row offsets: the neighbours of cell i are `neighbours[offsets[i]..offsets[i + 1]]`.
    pub offsets: Vec<usize>,
    /// Neighbour ids, each row sorted.
    pub neighbours: Vec<u32>,
    /// Per cell: how many of its 2d faces lie on the boundary of the unit cube.
    pub boundary_faces: Vec<u8>,
}

/// Face neighbours of the `n` cells of a 2^d-tree of finest level `max_level`, where
/// `cell(i)` gives cell i's min corner in finest-cell units and its level, and `locate(q)`
/// the id and level of the cell containing the finest cell at `q`. Each cell looks across
/// each face for the cell containing the first finest cell beyond it and keeps it when it
/// is larger, or of equal size across an upper face; smaller neighbours find it from their
/// side, so every pair is found exactly once, without a hash map.
pub fn face_neighbours(
    n: usize,
    d: usize,
    max_level: u8,
    cell: impl Fn(usize) -> ([u32; MAX_DIM], u8) + Sync,
    locate: impl Fn(&[u32; MAX_DIM]) -> (u32, u8) + Sync,
) -> FaceAdjacency {
    let m = max_level as u32;
    let found: Vec<(Vec<u32>, u8)> = (0..n)
        .into_par_iter()
        .map(|i| {
            let (base, level) = cell(i);
            let span = 1u64 << (m - level as u32);
            let mut out = Vec::new();
            let mut boundary = 0u8;
            for axis in 0..d {
                for upward in [true, false] {
                    let mut q = base;
                    if upward {
                        let beyond = base[axis] as u64 + span;
                        if beyond >= 1u64 << m {
                            boundary += 1;
                            continue;
                        }
                        q[axis] = beyond as u32;
                    } else {
                        if base[axis] == 0 {
                            boundary += 1;
                            continue;
                        }
                        q[axis] = base[axis] - 1;
                    }
                    let (j, other) = locate(&q);
                    if other < level || (other == level && upward) {
                        out.push(j);
                    }
                }
            }
            (out, boundary)
        })
        .collect();
    let mut degree = vec![0usize; n];
    for (i, (list, _)) in found.iter().enumerate() {
        degree[i] += list.len();
        for &j in list {
            degree[j as usize] += 1;
        }
    }
    let mut offsets = Vec::with_capacity(n + 1);
    offsets.push(0);
    for k in 0..n {
        offsets.push(offsets[k] + degree[k]);
    }
    let mut fill = offsets[..n].to_vec();
    let mut neighbours = vec![0u32; offsets[n]];
    for (i, (list, _)) in found.iter().enumerate() {
        for &j in list {
            neighbours[fill[i]] = j;
            fill[i] += 1;
            neighbours[fill[j as usize]] = i as u32;
            fill[j as usize] += 1;
        }
    }
    let boundary_faces = found.iter().map(|&(_, b)| b).collect();
    drop(found);
    let chunks = row_chunks(n, ROWS_PER_JOB);
    let parts = split_entries(&mut neighbours, &offsets, &chunks);
    chunks.par_iter().zip(parts).for_each(|(rows, nb)| {
        let base = offsets[rows.start];
        for i in rows.clone() {
            nb[offsets[i] - base..offsets[i + 1] - base].sort_unstable();
        }
    });
    FaceAdjacency {
        offsets,
        neighbours,
        boundary_faces,
    }
}

/// Per leaf of `tree`, the cell among `old_leaves` (the leaf nodes of an earlier version
/// of the same tree, by id) that contains it.
pub fn origins(old_leaves: &[u32], tree: &Tree) -> Vec<u32> {
    let children = 1u32 << tree.dimension();
    let mut origin = vec![u32::MAX; tree.leaf_count()];
    let mut stack = Vec::new();
    for (o, &v) in old_leaves.iter().enumerate() {
        stack.push(v);
        while let Some(u) = stack.pop() {
            let node = &tree.nodes()[u as usize];
            if node.is_leaf() {
                origin[tree.leaf_id_of_node(u) as usize] = o as u32;
            } else {
                stack.extend((0..children).map(|c| node.first_child + c));
            }
        }
    }
    origin
}

/// Every face neighbour of leaf `i` (larger, equal and smaller ones), sorted by id, with
/// the eq. 5 weights, and the summed weight of its faces on the cube's boundary. Across
/// each face the tree is descended to the leaves that touch it.
pub fn full_row(tree: &Tree, i: usize) -> (Vec<(u32, f64)>, f64) {
    let d = tree.dimension();
    let m_max = tree.max_level();
    let leaf = tree.leaf(i);
    let m = leaf.level;
    let own = border_weight(d, m_max, m);
    let (mut row, mut boundary) = (Vec::new(), 0.0);
    let mut stack = Vec::new();
    for axis in 0..d {
        for upward in [true, false] {
            let c = leaf.coords[axis];
            let mut coords = leaf.coords;
            if upward && (c as u64) + 1 < 1u64 << m {
                coords[axis] = c + 1;
            } else if !upward && c > 0 {
                coords[axis] = c - 1;
            } else {
                boundary += own;
                continue;
            }
            // The children touching the face lie on the face's side along the axis.
            let side = u32::from(!upward);
            stack.push(tree.locate_cell(m, &coords));
            while let Some(v) = stack.pop() {
                let node = &tree.nodes()[v as usize];
                if node.is_leaf() {
                    let w = border_weight(d, m_max, m.max(node.level));
                    row.push((tree.leaf_id_of_node(v), w));
                } else {
                    stack.extend(
                        (0..1u32 << d)
                            .filter(|&ch| (ch >> axis) & 1 == side)
                            .map(|ch| node.first_child + ch),
                    );
                }
            }
        }
    }
    row.sort_unstable_by_key(|&(j, _)| j);
    (row, boundary)
}

/// Border weight of eq. 5 between an m-cell and an n-cell, given `finer = max(m, n)`.
pub fn border_weight(dimension: usize, max_level: u8, finer: u8) -> f64 {
    let exponent = (dimension as i32 - 1) * (max_level as i32 - finer as i32);
    2f64.powi(exponent)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::sampling::Sequence;

    /// Brute force: two boxes are face neighbours when they touch along one axis and
    /// overlap with positive length along every other.
    fn brute(tree: &Tree) -> Vec<(usize, usize)> {
        let d = tree.dimension();
        let n = tree.leaf_count();
        let mut pairs = Vec::new();
        for i in 0..n {
            for j in i + 1..n {
                let (ai, si) = (tree.cell_min(i), tree.cell_size(i));
                let (aj, sj) = (tree.cell_min(j), tree.cell_size(j));
                let mut touching = 0;
                let mut overlapping = 0;
                for k in 0..d {
                    let lo = ai[k].max(aj[k]);
                    let hi = (ai[k] + si).min(aj[k] + sj);
                    if hi > lo {
                        overlapping += 1;
                    } else if hi == lo {
                        touching += 1;
                    }
                }
                if touching == 1 && overlapping == d - 1 {
                    pairs.push((i, j));
                }
            }
        }
        pairs
    }

    #[test]
    fn neighbours_match_brute_force_on_an_uneven_tree() {
        for d in 1..=3 {
            let seq = Sequence::new(d, 4, None);
            let mut tree = Tree::new(d, 4);
            // Split unevenly: root, then its first child, then that child's last child.
            tree.split(0, &seq, &[]);
            tree.split(1, &seq, &[]);
            let last = tree.nodes().len() as u32 - 1;
            tree.split(last, &seq, &[]);
            tree.renumber();
            let graph = CellGraph::build(&tree);
            let mut ours = Vec::new();
            for i in 0..graph.len() {
                let (nb, w) = graph.neighbours(i);
                for (&j, &wij) in nb.iter().zip(w) {
                    let finer = tree.leaf(i).level.max(tree.leaf(j as usize).level);
                    assert_eq!(wij, border_weight(d, 4, finer));
                    if (j as usize) > i {
                        ours.push((i, j as usize));
                    }
                }
            }
            ours.sort();
            assert_eq!(ours, brute(&tree), "d = {d}");
        }
    }

    /// Splits `count` random leaves (below the finest level) of `tree`, biased towards a
    /// corner so that splits cluster as a channel's do.
    fn split_random(tree: &mut Tree, seq: &Sequence, rng: &mut crate::rng::SplitMix, count: usize) {
        for _ in 0..count {
            let n = tree.leaf_count();
            let pick = (rng.next_u64() % n as u64) as usize;
            let pick = pick * pick / n.max(1);
            let v = tree.leaf_nodes()[pick];
            if tree.nodes()[v as usize].level < tree.max_level() {
                tree.split(v, seq, &[]);
                tree.renumber();
            }
        }
    }

    #[test]
    fn the_updated_graph_equals_a_rebuilt_one_after_random_local_splits() {
        let mut rng = crate::rng::SplitMix::new(11);
        for d in [1, 2, 3, 4, 6] {
            let m = if d >= 4 { 3 } else { 5 };
            let seq = Sequence::new(d, m, None);
            let mut tree = Tree::new(d, m);
            split_random(&mut tree, &seq, &mut rng, 3);
            let mut graph = CellGraph::build(&tree);
            for round in 0..6 {
                let old_leaves = tree.leaf_nodes().to_vec();
                split_random(&mut tree, &seq, &mut rng, 1 + round % 3);
                let (updated, origin) = graph.update(&old_leaves, &tree, &[]);
                let rebuilt = CellGraph::build(&tree);
                assert_eq!(updated.offsets, rebuilt.offsets, "d = {d}, round {round}");
                assert_eq!(updated.neighbours, rebuilt.neighbours, "d = {d}");
                assert_eq!(updated.weights, rebuilt.weights, "d = {d}");
                assert_eq!(updated.boundary, rebuilt.boundary, "d = {d}");
                for (j, &o) in origin.iter().enumerate() {
                    let (cell, old) =
                        (tree.leaf(j), &tree.nodes()[old_leaves[o as usize] as usize]);
                    let shift = cell.level - old.level;
                    assert!((0..d).all(|a| cell.coords[a] >> shift == old.coords[a]));
                }
                graph = updated;
            }
        }
    }

    /// A symmetric choice of faces to cut, fixed per pair of tree nodes (as the planner's
    /// classification of a face is), so that it survives renumbering.
    fn cut_some(tree: &Tree) -> impl Fn(usize, usize) -> bool + Sync + '_ {
        move |i, j| {
            let (a, b) = (tree.leaf_nodes()[i], tree.leaf_nodes()[j]);
            let key = (a.min(b) as u64) << 32 | a.max(b) as u64;
            key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 62 == 0
        }
    }

    /// Cuts the faces of [`cut_some`], passing [`CellGraph::cut`] only the rows that hold
    /// one (as the planner passes the cells of its walls).
    fn cut_listed(graph: &mut CellGraph, tree: &Tree) {
        let is_wall = cut_some(tree);
        let rows: Vec<u32> = (0..graph.len())
            .filter(|&i| {
                graph
                    .neighbours(i)
                    .0
                    .iter()
                    .any(|&j| is_wall(i, j as usize))
            })
            .map(|i| i as u32)
            .collect();
        graph.cut(&rows, is_wall);
    }

    #[test]
    fn cut_faces_leave_both_rows_and_count_as_walls_also_after_updates() {
        let mut rng = crate::rng::SplitMix::new(5);
        for d in [2, 3, 6] {
            let m = if d == 6 { 3 } else { 5 };
            let seq = Sequence::new(d, m, None);
            let mut tree = Tree::new(d, m);
            split_random(&mut tree, &seq, &mut rng, 6);
            let mut graph = CellGraph::build(&tree);
            cut_listed(&mut graph, &tree);
            for round in 0..5 {
                let full = CellGraph::build(&tree);
                let is_wall = cut_some(&tree);
                let mut cut = 0;
                for i in 0..full.len() {
                    let (nb, w) = full.neighbours(i);
                    let kept: Vec<(u32, f64)> = nb
                        .iter()
                        .zip(w)
                        .filter(|&(&j, _)| !is_wall(i, j as usize))
                        .map(|(&j, &wj)| (j, wj))
                        .collect();
                    let walls: f64 = nb
                        .iter()
                        .zip(w)
                        .filter(|&(&j, _)| is_wall(i, j as usize))
                        .map(|(_, &wj)| wj)
                        .sum();
                    cut += nb.len() - kept.len();
                    let (gn, gw) = graph.neighbours(i);
                    let ours: Vec<(u32, f64)> =
                        gn.iter().copied().zip(gw.iter().copied()).collect();
                    assert_eq!(ours, kept, "d = {d}, round {round}, cell {i}");
                    assert_eq!(graph.wall_weight(i), walls, "d = {d}, cell {i}");
                    assert_eq!(graph.boundary_weight(i), full.boundary_weight(i));
                    for &j in gn {
                        assert!(graph.neighbours(j as usize).0.contains(&(i as u32)));
                    }
                }
                let leaves = tree.leaf_nodes();
                let mut walls: Vec<(u32, u32)> = (0..full.len())
                    .flat_map(|i| full.neighbours(i).0.iter().map(move |&j| (i, j as usize)))
                    .filter(|&(i, j)| i < j && is_wall(i, j))
                    .map(|(i, j)| (leaves[i].min(leaves[j]), leaves[i].max(leaves[j])))
                    .collect();
                walls.sort_unstable();
                drop(is_wall);
                assert!(cut > 0, "d = {d}: the test cuts nothing");
                assert_eq!(graph.has_walls(), cut > 0);
                let old_leaves = tree.leaf_nodes().to_vec();
                split_random(&mut tree, &seq, &mut rng, 2);
                let (updated, _) = graph.update(&old_leaves, &tree, &walls);
                graph = updated;
                cut_listed(&mut graph, &tree);
            }
        }
    }
}
