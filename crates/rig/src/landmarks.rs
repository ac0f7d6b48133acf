//! Indices into MediaPipe Face Mesh's 478 landmarks (468 mesh points, then 10 iris points).
//!
//! "Left" and "right" are the subject's own: the subject's right eye is on the left of a
//! non-mirrored camera image.

/// Number of landmarks the mesh produces (with iris refinement).
pub const COUNT: usize = 478;

/// Points that move with the skull only: forehead, nose bridge and tip, nose wings, cheekbones
/// and the eye corners. No lips, jaw, lids or brows (they move with expressions), and no
/// silhouette points (they slide along the face when it turns).
pub const STABLE: [usize; 36] = [
    10, 151, 9, 109, 338, 108, 337, 67, 297, // forehead
    168, 6, 197, 195, 5, 4, 1, // nose bridge and tip
    98, 327, 129, 358, // nose wings
    116, 345, 117, 346, 118, 347, 123, 352, 50, 280, 101, 330, // cheekbones
    33, 263, 133, 362, // eye corners
];

/// One eye's landmarks.
#[derive(Debug, Clone, Copy)]
pub struct Eye {
    /// Corner on the image's left (the subject's right side of that eye).
    pub corner_image_left: usize,
    /// Corner on the image's right.
    pub corner_image_right: usize,
    /// Upper/lower lid pairs, from the image-left corner to the image-right one.
    pub lids: [(usize, usize); 3],
    /// Iris centre.
    pub iris: usize,
}

/// The subject's right eye (image left): outer corner 33, inner corner 133, iris 468.
pub const RIGHT_EYE: Eye = Eye {
    corner_image_left: 33,
    corner_image_right: 133,
    lids: [(160, 144), (159, 145), (158, 153)],
    iris: 468,
};

/// The subject's left eye (image right): inner corner 362, outer corner 263, iris 473.
pub const LEFT_EYE: Eye = Eye {
    corner_image_left: 362,
    corner_image_right: 263,
    lids: [(385, 380), (386, 374), (387, 373)],
    iris: 473,
};

/// Inner-lip pairs (upper, lower), the middle one being 13/14.
pub const INNER_LIPS: [(usize, usize); 3] = [(82, 87), (13, 14), (312, 317)];
pub const UPPER_INNER_LIP: usize = 13;
pub const LOWER_INNER_LIP: usize = 14;
/// Mouth corners: the subject's right (image left) and left.
pub const MOUTH_CORNER_RIGHT: usize = 61;
pub const MOUTH_CORNER_LEFT: usize = 291;

/// Brow points per side: inner half and outer half (upper and lower contour).
pub const BROW_RIGHT_INNER: [usize; 4] = [107, 66, 55, 65];
pub const BROW_RIGHT_OUTER: [usize; 4] = [70, 63, 46, 53];
pub const BROW_LEFT_INNER: [usize; 4] = [336, 296, 285, 295];
pub const BROW_LEFT_OUTER: [usize; 4] = [300, 293, 276, 283];

/// Iris centres, used to give the reference face its metric scale.
pub const IRIS_RIGHT: usize = 468;
pub const IRIS_LEFT: usize = 473;

/// The thesis's PnP points: eye outer corners, nose tip, mouth corners, chin.
pub const THESIS_PNP: [usize; 6] = [33, 263, 1, 61, 291, 152];
pub const FOREHEAD: usize = 10;
pub const CHIN: usize = 152;
