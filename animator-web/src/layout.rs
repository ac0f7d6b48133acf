//! Where avatars are shown: each in its own cell of a grid over the part of the page the panel
//! leaves free, its camera framing its head in that cell (letterboxed to the cell's shape), so
//! every head is whole and none overlaps another — or, for one avatar whose config asks for it,
//! the config's camera over the whole area.

use glam::{Mat4, Vec3};
use kamen_avatar::mapping::CameraHint;
use kamen_avatar::skeleton::Bounds;

const FOV_DEG: f32 = 35.0;
/// The thesis's camera.
const THESIS_FOV_DEG: f32 = 75.0;
/// What a cell shows around a head, in head sizes: the head with its hair and a little of the
/// shoulders, room to turn.
const FRAME_HEIGHT: f32 = 2.4;
const FRAME_WIDTH: f32 = 1.7;

/// A rectangle of the page in CSS pixels, from the top left.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    pub x: f32,
    pub y: f32,
    pub w: f32,
    pub h: f32,
}

impl Rect {
    pub fn aspect(&self) -> f32 {
        self.w / self.h.max(1.0)
    }

    fn contains(&self, other: &Rect) -> bool {
        let e = 1e-3;
        other.x >= self.x - e
            && other.y >= self.y - e
            && other.x + other.w <= self.x + self.w + e
            && other.y + other.h <= self.y + self.h + e
    }

    fn overlaps(&self, other: &Rect) -> bool {
        self.x < other.x + other.w
            && other.x < self.x + self.w
            && self.y < other.y + other.h
            && other.y < self.y + self.h
    }
}

/// What the layout needs to know of one avatar.
#[derive(Debug, Clone)]
pub struct Subject {
    /// Head bounds at rest with no placement.
    pub head: Bounds,
    /// World position of the head bone at rest with no placement.
    pub head_bone: Option<Vec3>,
    pub scale: Option<f32>,
    pub camera: Option<CameraHint>,
}

/// How one avatar is shown: its cell, its camera, and where it stands.
#[derive(Debug, Clone, PartialEq)]
pub struct Shot {
    pub cell: Rect,
    pub placement: Mat4,
    pub eye: Vec3,
    pub target: Vec3,
    pub fov_deg: f32,
}

/// The part of `page` the panel (its rectangle, when open) leaves free: the larger of the strip
/// beside it and the strip below it. A small panel (its collapsed button) is drawn over the
/// page: the heads are framed with margins it fits in.
pub fn free_area(page: Rect, panel: Option<Rect>) -> Rect {
    let Some(p) = panel.filter(|p| p.overlaps(&page) && p.w * p.h >= 0.08 * page.w * page.h) else {
        return page;
    };
    let left = Rect {
        w: (p.x - page.x).max(0.0),
        ..page
    };
    let below_top = p.y + p.h;
    let below = Rect {
        y: below_top,
        h: (page.y + page.h - below_top).max(0.0),
        ..page
    };
    // A head framed in a strip gets the strip's smaller side (scaled to a head's shape).
    let room = |r: &Rect| (r.w / FRAME_WIDTH).min(r.h / FRAME_HEIGHT);
    if room(&left) >= room(&below) {
        left
    } else {
        below
    }
}

/// The grid for `n` cells in `area`: the columns that give each head the most room.
fn grid(n: usize, area: Rect) -> (usize, usize) {
    (1..=n.max(1))
        .map(|cols| (cols, n.div_ceil(cols)))
        .max_by(|a, b| {
            let room = |&(cols, rows): &(usize, usize)| {
                (area.w / cols as f32 / FRAME_WIDTH).min(area.h / rows as f32 / FRAME_HEIGHT)
            };
            room(a)
                .total_cmp(&room(b))
                // Equal room: fewer empty cells.
                .then((b.0 * b.1).cmp(&(a.0 * a.1)))
        })
        .unwrap_or((1, 1))
}

/// Shows `subjects` in `area` (CSS pixels).
pub fn frame(subjects: &[Subject], area: Rect) -> Vec<Shot> {
    if let [one] = subjects
        && let Some(camera) = &one.camera
    {
        let scale = one.scale.unwrap_or(1.0);
        let (eye, target, fov_deg) = match camera {
            CameraHint::LookAt { position, target } => (*position, *target, FOV_DEG),
            CameraHint::Thesis { position, offset_y } => {
                let head = one.head_bone.unwrap_or(one.head.center()) * scale;
                (*position, head + Vec3::Y * *offset_y, THESIS_FOV_DEG)
            }
        };
        return vec![Shot {
            cell: area,
            placement: Mat4::from_scale(Vec3::splat(scale)),
            eye,
            target,
            fov_deg,
        }];
    }
    let (cols, rows) = grid(subjects.len(), area);
    let (cw, ch) = (area.w / cols as f32, area.h / rows as f32);
    let half_fov = (FOV_DEG.to_radians() / 2.0).tan();
    subjects
        .iter()
        .enumerate()
        .map(|(i, s)| {
            // The last row's cells are centred when it is not full.
            let row = i / cols;
            let in_row = if row + 1 == rows {
                subjects.len() - row * cols
            } else {
                cols
            };
            let offset = (cols - in_row) as f32 * cw / 2.0;
            let cell = Rect {
                x: area.x + offset + (i % cols) as f32 * cw,
                y: area.y + row as f32 * ch,
                w: cw,
                h: ch,
            };
            let scale = s.scale.unwrap_or(1.0);
            let size = s.head.size() * scale;
            let head = size.x.max(size.y).max(1e-4);
            let target = s.head.center() * scale;
            // Tall enough for the head box and wide enough for it at this cell's shape.
            let height = (FRAME_HEIGHT * head).max(FRAME_WIDTH * head / cell.aspect());
            let distance = height / 2.0 / half_fov + size.z / 2.0;
            Shot {
                cell,
                placement: Mat4::from_scale(Vec3::splat(scale)),
                eye: target + Vec3::Z * distance,
                target,
                fov_deg: FOV_DEG,
            }
        })
        .collect()
}

/// Where a world point lands in its shot, in CSS pixels (from the page's top left), and the
/// half height on screen of a world length `radius` there.
pub fn project(shot: &Shot, point: Vec3, radius: f32) -> (f32, f32, f32) {
    let view = glam::camera::rh::view::look_at_mat4(shot.eye, shot.target, Vec3::Y);
    let projection = glam::camera::rh::proj::opengl::perspective(
        shot.fov_deg.to_radians(),
        shot.cell.aspect(),
        0.01,
        100.0,
    );
    let clip = projection * view * point.extend(1.0);
    let (nx, ny) = (clip.x / clip.w, clip.y / clip.w);
    let x = shot.cell.x + (nx * 0.5 + 0.5) * shot.cell.w;
    let y = shot.cell.y + (0.5 - ny * 0.5) * shot.cell.h;
    let half = radius / (clip.w * (shot.fov_deg.to_radians() / 2.0).tan()) * shot.cell.h / 2.0;
    (x, y, half)
}

/// Every shot's cell is inside `area` and no two overlap (what [`frame`] promises).
pub fn cells_fit(shots: &[Shot], area: Rect) -> bool {
    shots.iter().enumerate().all(|(i, a)| {
        area.contains(&a.cell) && shots[i + 1..].iter().all(|b| !a.cell.overlaps(&b.cell))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn subject(min: Vec3, max: Vec3) -> Subject {
        Subject {
            head: Bounds { min, max },
            head_bone: None,
            scale: None,
            camera: None,
        }
    }

    const PAGE: Rect = Rect {
        x: 0.0,
        y: 0.0,
        w: 1280.0,
        h: 720.0,
    };

    /// The head box (head bounds) of `s` seen in `shot` lies inside the shot's cell.
    fn head_inside(shot: &Shot, s: &Subject) -> bool {
        let b = s.head;
        (0..8).all(|k| {
            let corner = Vec3::new(
                if k & 1 == 0 { b.min.x } else { b.max.x },
                if k & 2 == 0 { b.min.y } else { b.max.y },
                if k & 4 == 0 { b.min.z } else { b.max.z },
            );
            let (x, y, _) = project(shot, shot.placement.transform_point3(corner), 0.0);
            let c = shot.cell;
            x >= c.x && x <= c.x + c.w && y >= c.y && y <= c.y + c.h
        })
    }

    #[test]
    fn one_head_is_centred_in_the_page() {
        let s = subject(Vec3::new(-0.1, 1.5, -0.1), Vec3::new(0.1, 1.75, 0.12));
        let shots = frame(std::slice::from_ref(&s), PAGE);
        assert_eq!(shots.len(), 1);
        let (x, y, half) = project(&shots[0], s.head.center(), 0.125);
        assert!(
            (x - 640.0).abs() < 1.0 && (y - 360.0).abs() < 1.0,
            "{x} {y}"
        );
        // The head is a little under 1/2.4 of the page's height (its front is nearer).
        let share = 2.0 * half / 720.0;
        assert!(share > 0.33 && share < 1.0 / FRAME_HEIGHT, "{share}");
        assert!(head_inside(&shots[0], &s));
    }

    #[test]
    fn one_to_eight_heads_each_whole_in_its_own_cell() {
        let s = subject(Vec3::new(-0.09, 1.5, -0.1), Vec3::new(0.09, 1.74, 0.1));
        for area in [
            PAGE,
            Rect {
                x: 0.0,
                y: 300.0,
                w: 390.0,
                h: 544.0,
            },
        ] {
            for n in [1, 2, 3, 4, 5, 8] {
                let subjects = vec![s.clone(); n];
                let shots = frame(&subjects, area);
                assert_eq!(shots.len(), n);
                assert!(cells_fit(&shots, area), "{n} in {area:?}: {shots:?}");
                for shot in &shots {
                    assert!(head_inside(shot, &s), "{n} in {area:?}: {shot:?}");
                }
            }
        }
        // Eight on a wide page: four by two; on a phone: two by four.
        let (cols, rows) = grid(8, PAGE);
        assert_eq!((cols, rows), (4, 2));
        let phone = Rect {
            x: 0.0,
            y: 0.0,
            w: 390.0,
            h: 844.0,
        };
        assert_eq!(grid(8, phone), (2, 4));
    }

    #[test]
    fn an_open_panel_leaves_the_strip_with_the_most_room_and_its_button_none() {
        let phone = Rect {
            x: 0.0,
            y: 0.0,
            w: 390.0,
            h: 844.0,
        };
        // Expanded over the top of a phone: the head goes below it.
        let panel = Rect {
            x: 8.0,
            y: 8.0,
            w: 374.0,
            h: 420.0,
        };
        let free = free_area(phone, Some(panel));
        assert_eq!((free.y, free.h), (428.0, 416.0));
        // Beside a panel on the right of a wide page: the strip to its left.
        let side = Rect {
            x: 960.0,
            y: 8.0,
            w: 312.0,
            h: 600.0,
        };
        assert_eq!(free_area(PAGE, Some(side)).w, 960.0);
        // A collapsed panel's button is drawn over the page.
        let button = Rect {
            x: 300.0,
            y: 8.0,
            w: 82.0,
            h: 28.0,
        };
        assert_eq!(free_area(phone, Some(button)), phone);
        assert_eq!(free_area(phone, None), phone);
    }

    #[test]
    fn a_thesis_camera_looks_at_the_head_bone() {
        let mut s = subject(Vec3::ZERO, Vec3::ONE);
        s.scale = Some(2.0);
        s.head_bone = Some(Vec3::new(0.0, 0.8, 0.0));
        s.camera = Some(CameraHint::Thesis {
            position: Vec3::new(0.0, 1.6, 1.0),
            offset_y: 0.1,
        });
        let shots = frame(&[s], PAGE);
        assert_eq!(shots[0].target, Vec3::new(0.0, 1.7, 0.0));
        assert_eq!(shots[0].fov_deg, THESIS_FOV_DEG);
        assert_eq!(shots[0].placement, Mat4::from_scale(Vec3::splat(2.0)));
        assert_eq!(shots[0].cell, PAGE);
    }
}
