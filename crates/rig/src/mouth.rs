//! Vowel mouth shapes from how open and how wide the mouth is.

use kamen_protocol::Visemes;

/// Where each vowel sits in (open 0..1, width −1 narrow .. 1 wide): "a" open and relaxed, "i"
/// nearly closed and wide, "u" nearly closed and narrow, "e" half open and wide, "o" open and
/// rounded.
const PROTOTYPES: [(f32, f32); 5] = [
    (1.0, 0.0),
    (0.15, 0.8),
    (0.1, -0.9),
    (0.45, 0.5),
    (0.6, -0.6),
];

/// Visemes for a mouth `open` (0..1) and `width` (−1..1). Only the two closest vowels get weight
/// (blending all five leaves every mouth looking like "a"), scaled by how far the mouth is from
/// rest.
pub(crate) fn visemes(open: f32, width: f32, sigma: f32) -> Visemes {
    let activity = open.max(width.abs()).clamp(0.0, 1.0);
    let mut scores = PROTOTYPES.map(|(o, w)| {
        let d2 = (open - o).powi(2) + (width - w).powi(2);
        (-d2 / (sigma * sigma).max(1e-6)).exp()
    });
    let mut order = [0, 1, 2, 3, 4];
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    let top = scores[order[0]] + scores[order[1]];
    for (rank, &k) in order.iter().enumerate() {
        scores[k] = if rank < 2 && top > 0.0 {
            activity * scores[k] / top
        } else {
            0.0
        };
    }
    let [a, i, u, e, o] = scores;
    Visemes { a, i, u, e, o }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn at_most_two_visemes_and_rest_is_silent() {
        let v = visemes(0.0, 0.0, 0.35);
        assert_eq!([v.a, v.i, v.u, v.e, v.o], [0.0; 5]);
        let v = visemes(0.95, 0.0, 0.35);
        assert!(v.a > 0.7, "{v:?}");
        let v = visemes(0.1, -0.9, 0.35);
        assert!(v.u > v.o && v.u > 0.5, "{v:?}");
        for (o, w) in [(0.3, 0.3), (0.5, -0.2), (0.8, 0.6)] {
            let v = visemes(o, w, 0.35);
            let values = [v.a, v.i, v.u, v.e, v.o];
            assert!(values.iter().filter(|x| **x > 0.0).count() <= 2);
            assert!(values.iter().sum::<f32>() <= 1.0 + 1e-6);
        }
    }
}
