//! Where joint matrices go in the skinning texture: 3 RGBA32F texels per joint (the first three
//! rows of its matrix: a joint's is affine, its fourth row 0 0 0 1, and every texel the vertex
//! shader reads costs a software renderer per vertex), as many joints per row as the GPU's
//! texture width allows, rows below — so any joint count that fits the GPU's texture size
//! works, and one that does not is an error naming the limit.

/// The texture holding one skin's joint matrices.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JointTexture {
    pub width: u32,
    pub height: u32,
    pub joints_per_row: u32,
}

/// Texels (matrix rows) per joint.
pub const TEXELS_PER_JOINT: usize = 3;

impl JointTexture {
    /// The layout for `joints` joints on a GPU whose textures may be `max_size` texels wide and
    /// high (`MAX_TEXTURE_SIZE`).
    pub fn for_joints(joints: usize, max_size: u32) -> Result<JointTexture, String> {
        let per_row_max = (max_size as usize / TEXELS_PER_JOINT).max(1);
        let limit = per_row_max * max_size as usize;
        if joints > limit {
            return Err(format!(
                "a skin has {joints} joints; this GPU holds at most {limit} \
                 (MAX_TEXTURE_SIZE {max_size}: {per_row_max} joints per row × {max_size} rows)"
            ));
        }
        let joints = joints.max(1);
        let per_row = joints.min(per_row_max);
        Ok(JointTexture {
            width: (TEXELS_PER_JOINT * per_row) as u32,
            height: joints.div_ceil(per_row) as u32,
            joints_per_row: per_row as u32,
        })
    }

    /// The texel index (row-major from the top) of matrix row `row` of joint `joint`.
    pub fn texel(&self, joint: usize, row: usize) -> usize {
        let per_row = self.joints_per_row as usize;
        (joint / per_row) * self.width as usize + (joint % per_row) * TEXELS_PER_JOINT + row
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joints_fill_rows_then_wrap_and_the_limit_is_named() {
        let small = JointTexture::for_joints(3, 8192).unwrap();
        assert_eq!((small.width, small.height, small.joints_per_row), (9, 1, 3));
        let wide = JointTexture::for_joints(100, 64).unwrap();
        assert_eq!((wide.width, wide.height, wide.joints_per_row), (63, 5, 21));
        assert_eq!(wide.texel(22, 2), 63 + 3 + 2);
        // Every texel of every joint is distinct and inside the texture.
        let mut seen = vec![false; (wide.width * wide.height) as usize];
        for j in 0..100 {
            for r in 0..TEXELS_PER_JOINT {
                let t = wide.texel(j, r);
                assert!(!std::mem::replace(&mut seen[t], true));
            }
        }
        assert!(JointTexture::for_joints(21 * 64, 64).is_ok());
        let e = JointTexture::for_joints(21 * 64 + 1, 64).unwrap_err();
        assert!(
            e.contains("1345 joints") && e.contains("MAX_TEXTURE_SIZE 64"),
            "{e}"
        );
    }
}
