//! The 2^d-tree decomposition of the unit cube (paper section 3.1).
//!
//! Nodes live in one flat vector; the 2^d children of a split node are stored
//! contiguously, child `c` holding bit `i` of `c` as its offset along axis `i`. Leaves are
//! numbered in depth-first order ([`Tree::renumber`]), which makes leaf ids deterministic.
//! Every node keeps the samples that fell inside it and its free/obstacle counts, from
//! which its transparency (eq. 1-2) follows.

use crate::plan::sampling::Sequence;
use crate::space::{side, CellClass, MAX_DIM};

/// Marks a node without children.
pub const NO_CHILD: u32 = u32::MAX;

/// One node of the tree: an axis-aligned cell of side 2^-level.
#[derive(Clone, Debug)]
pub struct Node {
    /// Partition level m (side 2^-m).
    pub level: u8,
    /// Integer coordinates in units of the cell's own side.
    pub coords: [u32; MAX_DIM],
    /// Index of the first of the 2^d children, or [`NO_CHILD`].
    pub first_child: u32,
    /// Number of free samples inside the cell.
    pub free: u32,
    /// Number of obstacle samples inside the cell.
    pub obstacle: u32,
    /// How many samples of the cell's own subsequence have been drawn (a prefix).
    pub drawn: u64,
    /// Colour of each drawn sample, bit j of word j/64 set when sample j is free. The
    /// points themselves are not stored: [`Sequence::sample_in_cell`] regenerates them.
    pub colours: Vec<u64>,
    /// Closed by the planner: a finest mixed cell the roadmap could not pass through,
    /// treated as opaque from then on.
    pub closed: bool,
    /// What geometry certified about the whole cell (then it takes no samples; the
    /// children of a certified cell inherit its class).
    pub certified: CellClass,
    /// Whether geometry has been asked about the cell.
    pub classified: bool,
}

impl Node {
    /// Whether the cell's sample `j` (< drawn) is free.
    pub fn sample_is_free(&self, j: u64) -> bool {
        self.colours
            .get((j / 64) as usize)
            .is_some_and(|w| (w >> (j % 64)) & 1 == 1)
    }

    /// Records the colour of the next sample of the subsequence.
    pub fn push_sample(&mut self, free: bool) {
        let j = self.drawn;
        if j.is_multiple_of(64) {
            self.colours.push(0);
        }
        if free {
            if let Some(w) = self.colours.last_mut() {
                *w |= 1 << (j % 64);
            }
            self.free += 1;
        } else {
            self.obstacle += 1;
        }
        self.drawn += 1;
    }
}

impl Node {
    /// Transparency T (eq. 1): the mean colour of the samples, +1 free, -1 obstacle.
    pub fn transparency(&self) -> f64 {
        if self.closed {
            return -1.0;
        }
        match self.certified {
            CellClass::Free => return 1.0,
            CellClass::Obstacle => return -1.0,
            CellClass::Unknown => {}
        }
        let k = self.free + self.obstacle;
        if k == 0 {
            0.0
        } else {
            (self.free as f64 - self.obstacle as f64) / k as f64
        }
    }

    /// A leaf at `level` and `coords` with no samples, classified when `certified` is
    /// known.
    fn unsampled(level: u8, coords: [u32; MAX_DIM], certified: CellClass) -> Node {
        Node {
            level,
            coords,
            first_child: NO_CHILD,
            free: 0,
            obstacle: 0,
            drawn: 0,
            colours: Vec::new(),
            closed: false,
            certified,
            classified: certified != CellClass::Unknown,
        }
    }

    /// Whether the node has no children.
    pub fn is_leaf(&self) -> bool {
        self.first_child == NO_CHILD
    }
}

/// The 2^d-tree.
#[derive(Clone, Debug)]
pub struct Tree {
    dimension: usize,
    max_level: u8,
    nodes: Vec<Node>,
    leaves: Vec<u32>,
    leaf_of_node: Vec<u32>,
}

impl Tree {
    /// A tree holding only the root cell, the unit cube.
    pub fn new(dimension: usize, max_level: u8) -> Self {
        let root = Node::unsampled(0, [0; MAX_DIM], CellClass::Unknown);
        Tree {
            dimension,
            max_level,
            nodes: vec![root],
            leaves: vec![0],
            leaf_of_node: vec![0],
        }
    }

    /// C-space dimension d.
    pub fn dimension(&self) -> usize {
        self.dimension
    }

    /// Maximum level M.
    pub fn max_level(&self) -> u8 {
        self.max_level
    }

    /// All nodes, leaves and inner ones.
    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    /// Mutable access to a node (its sample bookkeeping).
    pub fn node_mut(&mut self, node: u32) -> &mut Node {
        &mut self.nodes[node as usize]
    }

    /// Number of leaves.
    pub fn leaf_count(&self) -> usize {
        self.leaves.len()
    }

    /// The node of leaf `id`.
    pub fn leaf(&self, id: usize) -> &Node {
        &self.nodes[self.leaves[id] as usize]
    }

    /// Node index of every leaf, by leaf id.
    pub fn leaf_nodes(&self) -> &[u32] {
        &self.leaves
    }

    /// The leaf id of a node (only meaningful for leaves).
    pub fn leaf_id_of_node(&self, node: u32) -> u32 {
        self.leaf_of_node[node as usize]
    }

    /// Lower corner of leaf `id` in the unit cube.
    pub fn cell_min(&self, id: usize) -> Vec<f64> {
        let n = self.leaf(id);
        let size = self.cell_size(id);
        n.coords[..self.dimension]
            .iter()
            .map(|&c| c as f64 * size)
            .collect()
    }

    /// Side length of leaf `id`.
    pub fn cell_size(&self, id: usize) -> f64 {
        side(self.leaf(id).level)
    }

    /// Centre of leaf `id`.
    pub fn cell_center(&self, id: usize) -> Vec<f64> {
        let s = self.cell_size(id);
        self.cell_min(id).into_iter().map(|m| m + 0.5 * s).collect()
    }

    /// The finest-cell coordinates (level M) of a point of the unit cube; points on the
    /// upper face belong to the last cell.
    pub fn finest_of_point(&self, x: &[f64], q: &mut [u32; MAX_DIM]) {
        crate::space::finest_of_point(&x[..self.dimension], self.max_level as u32, q);
    }

    /// The leaf node containing the finest cell `q`.
    pub fn locate_finest(&self, q: &[u32]) -> u32 {
        let mut node = 0u32;
        loop {
            let n = &self.nodes[node as usize];
            if n.is_leaf() {
                return node;
            }
            let shift = self.max_level - n.level - 1;
            let mut child = 0u32;
            for (i, &qi) in q.iter().enumerate().take(self.dimension) {
                child |= ((qi >> shift) & 1) << i;
            }
            node = n.first_child + child;
        }
    }

    /// The deepest node containing the cell at `level` with integer `coords` (level
    /// units): that cell's own node where the tree reaches it, else the leaf around it.
    pub fn locate_cell(&self, level: u8, coords: &[u32]) -> u32 {
        let mut node = 0u32;
        loop {
            let n = &self.nodes[node as usize];
            if n.is_leaf() || n.level >= level {
                return node;
            }
            let shift = level - n.level - 1;
            let mut child = 0u32;
            for (i, &c) in coords.iter().enumerate().take(self.dimension) {
                child |= ((c >> shift) & 1) << i;
            }
            node = n.first_child + child;
        }
    }

    /// Id of the leaf containing point `x` of the unit cube.
    pub fn locate(&self, x: &[f64]) -> usize {
        let mut q = [0u32; MAX_DIM];
        self.finest_of_point(x, &mut q);
        self.leaf_of_node[self.locate_finest(&q) as usize] as usize
    }

    /// Splits a leaf into its 2^d children and hands its samples down: the cell's
    /// sample `j` is sample `j div 2^d` of the child whose digit is `j mod 2^d`, so each
    /// child holds a prefix of its own subsequence. `extras` are free points that are not
    /// part of the sequence (start, goal); the child containing each is credited with it.
    /// Leaf ids are stale until [`Tree::renumber`].
    pub fn split(&mut self, node: u32, sequence: &Sequence, extras: &[Vec<f64>]) {
        let d = self.dimension;
        let first = self.nodes.len() as u32;
        let parent = &mut self.nodes[node as usize];
        debug_assert!(parent.is_leaf() && parent.level < self.max_level);
        let level = parent.level + 1;
        let coords = parent.coords;
        let drawn = parent.drawn;
        let colours = std::mem::take(&mut parent.colours);
        parent.first_child = first;
        let parent_level = parent.level;
        let certified = parent.certified;
        let children = 1u64 << d;
        for c in 0..1usize << d {
            let mut cc = [0u32; MAX_DIM];
            for i in 0..d {
                cc[i] = (coords[i] << 1) | ((c >> i) & 1) as u32;
            }
            let digit = sequence.child_digit(parent_level, &coords, c);
            let mut child = Node::unsampled(level, cc, certified);
            let inherited = sequence.inherited(drawn, digit);
            for k in 0..inherited {
                let j = digit as u64 + k * children;
                let free = (colours[(j / 64) as usize] >> (j % 64)) & 1 == 1;
                child.push_sample(free);
            }
            self.nodes.push(child);
        }
        let shift = self.max_level - level;
        let mut q = [0u32; MAX_DIM];
        for x in extras {
            self.finest_of_point(x, &mut q);
            if (0..d).all(|i| q[i] >> (shift + 1) == coords[i]) {
                let c: u32 = (0..d).map(|i| ((q[i] >> shift) & 1) << i).sum();
                self.nodes[(first + c) as usize].free += 1;
            }
        }
    }

    /// Numbers the leaves in depth-first order (children in offset order).
    pub fn renumber(&mut self) {
        self.leaves.clear();
        self.leaf_of_node = vec![u32::MAX; self.nodes.len()];
        let mut stack = vec![0u32];
        let children = 1u32 << self.dimension;
        while let Some(node) = stack.pop() {
            let n = &self.nodes[node as usize];
            if n.is_leaf() {
                self.leaf_of_node[node as usize] = self.leaves.len() as u32;
                self.leaves.push(node);
            } else {
                for c in (0..children).rev() {
                    stack.push(n.first_child + c);
                }
            }
        }
    }

    /// Approximate heap bytes held by the tree (nodes, leaf index, sample colours).
    pub fn memory_bytes(&self) -> usize {
        let samples: usize = self.nodes.iter().map(|n| n.colours.capacity() * 8).sum();
        self.nodes.capacity() * std::mem::size_of::<Node>()
            + (self.leaves.capacity() + self.leaf_of_node.capacity()) * 4
            + samples
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locate_finds_the_leaf_after_splits() {
        let seq = Sequence::new(2, 3, None);
        let mut tree = Tree::new(2, 3);
        tree.split(0, &seq, &[]);
        tree.split(3, &seq, &[]); // node 3: the root's child with offset 0b10 (x = 0, y = 1)
        tree.renumber();
        assert_eq!(tree.leaf_count(), 7);
        for id in 0..tree.leaf_count() {
            let c = tree.cell_center(id);
            assert_eq!(tree.locate(&c), id);
        }
        assert_eq!(tree.locate(&[1.0, 1.0]), tree.locate(&[0.99, 0.99]));
    }
}
