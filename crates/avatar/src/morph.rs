//! CPU morph target blending: only non-zero weights, only the vertices a target moves, and only
//! the vertices touched last time are restored — a 65-target head with a few active targets
//! costs a few thousand vertex updates, not 65 × 22 000.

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

    /// Blends for `weights` (one per target); returns false, doing nothing, when they are the
    /// ones of the last call.
    pub fn update(&mut self, primitive: &Primitive, weights: &[f32]) -> bool {
        let n = primitive.targets.len();
        let same = (0..n).all(|i| weights.get(i).copied().unwrap_or(0.0) == self.weights[i]);
        if same {
            return false;
        }
        for &v in &self.touched {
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
                }
                self.positions[vi] += *dp * w;
                self.normals[vi] += *dn * w;
            }
        }
        true
    }
}
