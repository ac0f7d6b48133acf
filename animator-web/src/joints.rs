//! Where joint matrices go in the skinning texture: 4 RGBA32F texels per joint, as many joints
//! per row as the GPU's texture width allows, rows below — so any joint count that fits the
//! GPU's texture size works, and one that does not is an error naming the limit.

/// The texture holding one skin's joint matrices.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JointTexture {
    pub width: u32,
    pub height: u32,
    pub joints_per_row: u32,
}

impl JointTexture {
    /// The layout for `joints` joints on a GPU whose textures may be `max_size` texels wide and
    /// high (`MAX_TEXTURE_SIZE`).
    pub fn for_joints(joints: usize, max_size: u32) -> Result<JointTexture, String> {
        let per_row_max = (max_size / 4).max(1) as usize;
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
            width: 4 * per_row as u32,
            height: joints.div_ceil(per_row) as u32,
            joints_per_row: per_row as u32,
        })
    }

    /// The texel index (row-major from the top) of column `column` of joint `joint`.
    pub fn texel(&self, joint: usize, column: usize) -> usize {
        let per_row = self.joints_per_row as usize;
        (joint / per_row) * self.width as usize + (joint % per_row) * 4 + column
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joints_fill_rows_then_wrap_and_the_limit_is_named() {
        let small = JointTexture::for_joints(3, 8192).unwrap();
        assert_eq!(
            (small.width, small.height, small.joints_per_row),
            (12, 1, 3)
        );
        let wide = JointTexture::for_joints(100, 64).unwrap();
        assert_eq!((wide.width, wide.height, wide.joints_per_row), (64, 7, 16));
        assert_eq!(wide.texel(17, 2), 64 + 4 + 2);
        // Every texel of every joint is distinct and inside the texture.
        let mut seen = vec![false; (wide.width * wide.height) as usize];
        for j in 0..100 {
            for c in 0..4 {
                let t = wide.texel(j, c);
                assert!(!std::mem::replace(&mut seen[t], true));
            }
        }
        assert!(JointTexture::for_joints(16 * 64, 64).is_ok());
        let e = JointTexture::for_joints(16 * 64 + 1, 64).unwrap_err();
        assert!(
            e.contains("1025 joints") && e.contains("MAX_TEXTURE_SIZE 64"),
            "{e}"
        );
    }
}
