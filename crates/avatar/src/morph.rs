//! CPU morph target blending: only non-zero weights, only the vertices a target moves, and only
//! the vertices touched last time are restored — a 65-target head with a few active targets
//! costs a few thousand vertex updates, not 65 × 22 000.

use std::ops::Range;

use glam::Vec3;

use crate::model::Primitive;

/// Blended positions and normals of one primitive.
#[derive(Debug, Clone)]
pub struct Morpher {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    touched: Vec<u32>,
    is_touched: Vec<bool>,
    weights: Vec<f32>,
}

impl Morpher {
    pub fn new(primitive: &Primitive) -> Morpher {
        Morpher {
            positions: primitive.positions.to_vec(),
            normals: primitive.normals.to_vec(),
            touched: Vec::new(),
            is_touched: vec![false; primitive.positions.len()],
            weights: vec![0.0; primitive.targets.len()],
        }
    }

    /// Blends for `weights` (one per target). Returns the range of vertices that changed (what
    /// the GPU copy needs again), or `None`, doing nothing, when the weights are the last call's.
    pub fn update(&mut self, primitive: &Primitive, weights: &[f32]) -> Option<Range<usize>> {
        let n = primitive.targets.len();
        let same = (0..n).all(|i| weights.get(i).copied().unwrap_or(0.0) == self.weights[i]);
        if same {
            return None;
        }
        let mut changed = Span::default();
        for &v in &self.touched {
            changed.add(v);
            let v = v as usize;
            self.positions[v] = primitive.positions[v];
            self.normals[v] = primitive.normals[v];
            self.is_touched[v] = false;
        }
        self.touched.clear();
        for (i, target) in primitive.targets.iter().enumerate() {
            let w = weights.get(i).copied().unwrap_or(0.0);
            self.weights[i] = w;
            if w == 0.0 {
                continue;
            }
            for ((&v, dp), dn) in target
                .vertices
                .iter()
                .zip(&target.positions)
                .zip(&target.normals)
            {
                let vi = v as usize;
                if !self.is_touched[vi] {
                    self.is_touched[vi] = true;
                    self.touched.push(v);
                    changed.add(v);
                }
                self.positions[vi] += *dp * w;
                self.normals[vi] += *dn * w;
            }
        }
        Some(changed.range())
    }
}

/// The smallest range holding the vertices added.
#[derive(Debug, Clone, Default)]
struct Span {
    bounds: Option<(u32, u32)>,
}

impl Span {
    fn add(&mut self, v: u32) {
        self.bounds = Some(match self.bounds {
            None => (v, v),
            Some((lo, hi)) => (lo.min(v), hi.max(v)),
        });
    }

    /// Adds the vertices in `range` (none when it is empty).
    fn add_range(&mut self, range: &Range<usize>) {
        if !range.is_empty() {
            self.add(range.start as u32);
            self.add((range.end - 1) as u32);
        }
    }

    fn range(&self) -> Range<usize> {
        self.bounds
            .map_or(0..0, |(lo, hi)| lo as usize..hi as usize + 1)
    }
}

/// Which of several GPU copies of a morphed primitive's vertices a frame writes, and which
/// vertices that copy must take again: all that changed since it was last written. Copies are
/// written in turn so that a frame never writes into one a queued frame still reads.
#[derive(Debug, Clone)]
pub struct CopyRing {
    current: usize,
    /// By copy: the vertices changed since it was last written.
    stale: Vec<Span>,
}

impl CopyRing {
    /// `copies` copies, all holding the rest vertices (at least one).
    pub fn new(copies: usize) -> CopyRing {
        CopyRing {
            current: 0,
            stale: vec![Span::default(); copies.max(1)],
        }
    }

    /// The copy to draw from.
    pub fn current(&self) -> usize {
        self.current
    }

    /// The vertices in `changed` moved ([`Morpher::update`]'s range): moves to the next copy and
    /// returns the vertices to write into it.
    pub fn advance(&mut self, changed: Range<usize>) -> Range<usize> {
        for stale in &mut self.stale {
            stale.add_range(&changed);
        }
        self.current = (self.current + 1) % self.stale.len();
        std::mem::take(&mut self.stale[self.current]).range()
    }
}
