//! The cell graph: face neighbours of the leaves across levels, with the border weights of
//! eq. 5, `w_ij = 2^((d-1)(M - max(m_i, m_j)))` — the size of the shared border measured in
//! M-cells.
//!
//! Each leaf looks across each of its 2d faces for a neighbour of equal or larger size
//! (the leaf containing the first finest cell beyond the face); smaller neighbours find it
//! from their side. Every pair is thus found exactly once, without a hash map.

use rayon::prelude::*;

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
}

impl CellGraph {
    /// Finds the face neighbours of every leaf of `tree` (leaf ids must be current).
    pub fn build(tree: &Tree) -> Self {
        let d = tree.dimension();
        let m_max = tree.max_level();
        let n = tree.leaf_count();
        // Pairs (i, j) with j equal or larger than i, each found once, and the weight of
        // the faces on the cube's boundary.
        let found: Vec<(Vec<(u32, f64)>, f64)> = (0..n)
            .into_par_iter()
            .map(|i| {
                let leaf = tree.leaf(i);
                let m = leaf.level;
                let shift = m_max - m;
                let mut base = [0u32; MAX_DIM];
                for a in 0..d {
                    base[a] = leaf.coords[a] << shift;
                }
                let mut out = Vec::new();
                let mut boundary = 0.0;
                let own = border_weight(d, m_max, m);
                for axis in 0..d {
                    for upward in [true, false] {
                        let c = leaf.coords[axis];
                        let mut q = base;
                        if upward {
                            if (c as u64) + 1 >= 1u64 << m {
                                boundary += own;
                                continue;
                            }
                            q[axis] = (c + 1) << shift;
                        } else {
                            if c == 0 {
                                boundary += own;
                                continue;
                            }
                            q[axis] = (c << shift) - 1;
                        }
                        let node = tree.locate_finest(&q);
                        let other = &tree.nodes()[node as usize];
                        let keep = other.level < m || (other.level == m && upward);
                        if keep {
                            let j = tree.leaf_id_of_node(node);
                            out.push((j, border_weight(d, m_max, m.max(other.level))));
                        }
                    }
                }
                (out, boundary)
            })
            .collect();
        let mut degree = vec![0usize; n];
        for (i, (list, _)) in found.iter().enumerate() {
            degree[i] += list.len();
            for &(j, _) in list {
                degree[j as usize] += 1;
            }
        }
        let mut offsets = Vec::with_capacity(n + 1);
        offsets.push(0);
        for k in 0..n {
            offsets.push(offsets[k] + degree[k]);
        }
        let total = offsets[n];
        let mut fill = offsets[..n].to_vec();
        let mut neighbours = vec![0u32; total];
        let mut weights = vec![0.0; total];
        for (i, (list, _)) in found.iter().enumerate() {
            for &(j, w) in list {
                let j = j as usize;
                neighbours[fill[i]] = j as u32;
                weights[fill[i]] = w;
                fill[i] += 1;
                neighbours[fill[j]] = i as u32;
                weights[fill[j]] = w;
                fill[j] += 1;
            }
        }
        let boundary = found.iter().map(|(_, b)| *b).collect();
        let mut graph = CellGraph {
            offsets,
            neighbours,
            weights,
            boundary,
        };
        graph.sort_rows();
        graph
    }

    /// Sorts every row by neighbour id, rows in parallel chunks.
    fn sort_rows(&mut self) {
        const ROWS: usize = 4096;
        let n = self.len();
        let offsets = &self.offsets;
        let mut jobs = Vec::with_capacity(n.div_ceil(ROWS));
        let (mut rest_n, mut rest_w) = (&mut self.neighbours[..], &mut self.weights[..]);
        for first in (0..n).step_by(ROWS) {
            let last = (first + ROWS).min(n);
            let len = offsets[last] - offsets[first];
            let (nb, tail_n) = rest_n.split_at_mut(len);
            let (w, tail_w) = rest_w.split_at_mut(len);
            jobs.push((first, last, nb, w));
            (rest_n, rest_w) = (tail_n, tail_w);
        }
        jobs.into_par_iter().for_each(|(first, last, nb, w)| {
            let base = offsets[first];
            let mut row: Vec<(u32, f64)> = Vec::new();
            for i in first..last {
                let (a, b) = (offsets[i] - base, offsets[i + 1] - base);
                if nb[a..b].windows(2).all(|p| p[0] < p[1]) {
                    continue;
                }
                row.clear();
                row.extend(nb[a..b].iter().copied().zip(w[a..b].iter().copied()));
                row.sort_by_key(|&(j, _)| j);
                for (k, (j, wj)) in row.iter().enumerate() {
                    nb[a + k] = *j;
                    w[a + k] = *wj;
                }
            }
        });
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

    /// Row offsets (CSR), neighbour ids and weights as flat arrays.
    pub fn raw_parts(&self) -> (&[usize], &[u32], &[f64]) {
        (&self.offsets, &self.neighbours, &self.weights)
    }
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
}
