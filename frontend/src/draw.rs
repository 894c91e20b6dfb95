//! The map drawing's geometry: where each tile, the robot, the sonars and the planned path go
//! on a canvas of a given size. Pure, so the maths is tested natively; the canvas code only
//! paints the [`Scene`] this builds.
//!
//! Tiles of one kind that touch along a row are merged into one rectangle, so a 100×100 map
//! of long clean lanes paints a few hundred rectangles rather than ten thousand.

use shared::pose::Estimate;
use shared::{Heading, Pos, Pose, Tile, TileMap};

/// Room around the grid, in tiles: sonar1 sits above the start-point, sonar2 right of the
/// end-point.
const MARGIN_TOP: f64 = 0.6;
const MARGIN_RIGHT: f64 = 0.6;
const MARGIN_LEFT: f64 = 0.1;
const MARGIN_BOTTOM: f64 = 0.1;

/// Every tile state in draw order, with its colour and its name in the legend.
pub const LEGEND: [(Tile, &str, &str); 5] = [
    (Tile::Uncleaned, "#d5dae1", "not cleaned"),
    (Tile::Cleaned, "#3fa66b", "cleaned"),
    (Tile::Detected, "#f0b429", "detected (t)"),
    (Tile::Rechecking, "#e0662f", "rechecking (p)"),
    (Tile::Obstacle, "#2e333b", "obstacle (x)"),
];

pub const ROBOT_COLOUR: &str = "#1f5fbf";
pub const PATH_COLOUR: &str = "#1f5fbf";
pub const PREVIEW_COLOUR: &str = "#7a3fbf";
pub const SONAR_COLOUR: &str = "#6b7280";
pub const START_COLOUR: &str = "#1f5fbf";
pub const END_COLOUR: &str = "#b8323c";

/// The colour a tile state is drawn in.
pub fn colour(tile: Tile) -> &'static str {
    LEGEND
        .iter()
        .find(|(t, _, _)| *t == tile)
        .map_or("#000", |(_, c, _)| c)
}

/// A rectangle in canvas pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rect {
    pub x: f64,
    pub y: f64,
    pub w: f64,
    pub h: f64,
}

/// Where the grid sits on a canvas: the tile's side and the grid's top-left corner, in pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Layout {
    pub tile: f64,
    pub left: f64,
    pub top: f64,
    pub width: u16,
    pub height: u16,
}

impl Layout {
    /// The largest grid that fits `w`×`h` pixels with room for the sonars, centred.
    pub fn fit(w: f64, h: f64, width: u16, height: u16) -> Layout {
        let (cols, rows) = (f64::from(width.max(1)), f64::from(height.max(1)));
        let across = cols + MARGIN_LEFT + MARGIN_RIGHT;
        let down = rows + MARGIN_TOP + MARGIN_BOTTOM;
        let tile = (w / across).min(h / down).max(0.0);
        Layout {
            tile,
            left: (w - tile * across) / 2.0 + tile * MARGIN_LEFT,
            top: (h - tile * down) / 2.0 + tile * MARGIN_TOP,
            width,
            height,
        }
    }

    /// The canvas height that fits a grid of this shape at `w` pixels wide, at most `max_h`.
    pub fn height_for(w: f64, width: u16, height: u16, max_h: f64) -> f64 {
        let across = f64::from(width.max(1)) + MARGIN_LEFT + MARGIN_RIGHT;
        let down = f64::from(height.max(1)) + MARGIN_TOP + MARGIN_BOTTOM;
        (w * down / across).min(max_h).max(0.0)
    }

    pub fn tile_rect(&self, pos: Pos) -> Rect {
        Rect {
            x: self.left + f64::from(pos.x) * self.tile,
            y: self.top + f64::from(pos.y) * self.tile,
            w: self.tile,
            h: self.tile,
        }
    }

    pub fn centre(&self, pos: Pos) -> (f64, f64) {
        (
            self.left + (f64::from(pos.x) + 0.5) * self.tile,
            self.top + (f64::from(pos.y) + 0.5) * self.tile,
        )
    }

    /// The whole grid's outline.
    pub fn grid(&self) -> Rect {
        Rect {
            x: self.left,
            y: self.top,
            w: f64::from(self.width) * self.tile,
            h: f64::from(self.height) * self.tile,
        }
    }

    /// The three corners of the robot's arrow on its tile: nose towards the heading.
    pub fn robot(&self, pose: Pose) -> [(f64, f64); 3] {
        self.arrow(self.centre(pose.pos), pose.heading)
    }

    /// Where the gateway believes the robot's centre is, in pixels (between tile centres when
    /// it is), and its doubt as pixel radii across and down (two standard deviations).
    pub fn estimated(&self, e: &Estimate) -> ((f64, f64), (f64, f64)) {
        let per_x = f64::from(self.width) * self.tile / e.floor.0.max(f64::EPSILON);
        let per_y = f64::from(self.height) * self.tile / e.floor.1.max(f64::EPSILON);
        (
            (self.left + e.x * per_x, self.top + e.y * per_y),
            (2.0 * e.sigma_x * per_x, 2.0 * e.sigma_y * per_y),
        )
    }

    /// The robot's arrow centred on `(cx, cy)`.
    pub fn arrow(&self, (cx, cy): (f64, f64), heading: Heading) -> [(f64, f64); 3] {
        let r = self.tile * 0.38;
        let (dx, dy) = match heading {
            Heading::North => (0.0, -1.0),
            Heading::East => (1.0, 0.0),
            Heading::South => (0.0, 1.0),
            Heading::West => (-1.0, 0.0),
        };
        // Perpendicular to the heading, for the two back corners.
        let (px, py) = (-dy, dx);
        [
            (cx + dx * r, cy + dy * r),
            (
                cx - dx * r * 0.7 + px * r * 0.8,
                cy - dy * r * 0.7 + py * r * 0.8,
            ),
            (
                cx - dx * r * 0.7 - px * r * 0.8,
                cy - dy * r * 0.7 - py * r * 0.8,
            ),
        ]
    }

    /// sonar1 above the start tile, sonar2 right of the end tile.
    pub fn sonars(&self) -> [Rect; 2] {
        let s = self.tile * 0.4;
        let start = self.tile_rect(Pos::new(0, 0));
        let end = self.tile_rect(Pos::new(
            self.width.saturating_sub(1),
            self.height.saturating_sub(1),
        ));
        [
            Rect {
                x: start.x + (start.w - s) / 2.0,
                y: start.y - s - self.tile * 0.1,
                w: s,
                h: s,
            },
            Rect {
                x: end.x + end.w + self.tile * 0.1,
                y: end.y + (end.h - s) / 2.0,
                w: s,
                h: s,
            },
        ]
    }

    /// The centres of a path's tiles, starting where the robot stands.
    pub fn path(&self, from: Option<Pos>, tiles: &[Pos]) -> Vec<(f64, f64)> {
        from.into_iter()
            .chain(tiles.iter().copied())
            .map(|p| self.centre(p))
            .collect()
    }
}

/// Everything to paint, in order.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    pub layout: Layout,
    /// Per tile state (in [`LEGEND`] order), the rectangles to fill.
    pub fills: Vec<(Tile, Vec<Rect>)>,
    /// Whether tiles are big enough for grid lines to help rather than hide them.
    pub grid_lines: bool,
}

impl Scene {
    /// The tiles of `map`, merged into rows of runs, laid out for a `w`×`h` canvas.
    pub fn of(map: &TileMap, w: f64, h: f64) -> Scene {
        let layout = Layout::fit(w, h, map.width(), map.height());
        let mut fills: Vec<(Tile, Vec<Rect>)> =
            LEGEND.iter().map(|(t, _, _)| (*t, Vec::new())).collect();
        let row_len = usize::from(map.width());
        for (y, row) in map.tiles().chunks(row_len.max(1)).enumerate() {
            let mut x = 0;
            while x < row.len() {
                let tile = row[x];
                let run = row[x..].iter().take_while(|t| **t == tile).count();
                let start = layout.tile_rect(Pos::new(x as u16, y as u16));
                if let Some((_, rects)) = fills.iter_mut().find(|(t, _)| *t == tile) {
                    rects.push(Rect {
                        w: start.w * run as f64,
                        ..start
                    });
                }
                x += run;
            }
        }
        Scene {
            layout,
            fills,
            grid_lines: layout.tile >= 8.0,
        }
    }

    /// How many rectangles the tiles take.
    pub fn rect_count(&self) -> usize {
        self.fills.iter().map(|(_, r)| r.len()).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0)
    }

    fn near(a: Rect, b: Rect) -> bool {
        close(a.x, b.x) && close(a.y, b.y) && close(a.w, b.w) && close(a.h, b.h)
    }

    #[test]
    fn the_grid_fits_and_is_centred_with_room_for_the_sonars() {
        // 8×8 in a 870×870 canvas: 8.7 tiles across and down, so 100 px tiles.
        let l = Layout::fit(870.0, 870.0, 8, 8);
        assert!(close(l.tile, 100.0));
        assert!(close(l.left, 10.0) && close(l.top, 60.0));
        let g = l.grid();
        assert!(g.x + g.w + 0.6 * l.tile <= 870.0 + 1e-9);
        assert!(g.y - 0.6 * l.tile >= -1e-9);
        // A wide canvas: the height decides and the grid is centred across.
        let wide = Layout::fit(2000.0, 870.0, 8, 8);
        assert!(close(wide.tile, 100.0));
        assert!(close(wide.left, (2000.0 - 870.0) / 2.0 + 10.0));
        // A phone: 360 px wide, 100×100 tiles still fit.
        let phone = Layout::fit(360.0, 360.0, 100, 100);
        assert!(phone.tile > 3.5 && phone.grid().w <= 360.0);
        assert!(close(Layout::height_for(870.0, 8, 8, 2000.0), 870.0));
        assert!(close(Layout::height_for(870.0, 8, 8, 500.0), 500.0));
    }

    #[test]
    fn the_estimate_lands_between_tile_centres_with_its_doubt() {
        let l = Layout::fit(800.0, 800.0, 8, 8);
        let on_tile = Estimate {
            x: 4.5,
            y: 1.5,
            sigma_x: 0.0,
            sigma_y: 0.0,
            heading: Heading::East,
            floor: (24.0, 24.0),
        };
        let (at, _) = l.estimated(&on_tile);
        assert_eq!(at, l.centre(Pos::new(1, 0)));
        let between = Estimate {
            x: 6.0,
            sigma_x: 0.75,
            ..on_tile
        };
        let ((x, _), (rx, _)) = l.estimated(&between);
        let (a, b) = (l.centre(Pos::new(1, 0)).0, l.centre(Pos::new(2, 0)).0);
        assert!((x - (a + b) / 2.0).abs() < 1e-9);
        assert!(
            (rx - l.tile / 2.0).abs() < 1e-9,
            "2σ of 0.75 units is half a tile"
        );
    }

    #[test]
    fn tiles_robot_and_sonars_land_where_they_belong() {
        let l = Layout::fit(870.0, 870.0, 8, 8);
        let rect = Rect {
            x: 210.0,
            y: 360.0,
            w: 100.0,
            h: 100.0,
        };
        assert!(near(l.tile_rect(Pos::new(2, 3)), rect));
        let (cx, cy) = l.centre(Pos::new(0, 0));
        assert!(close(cx, 60.0) && close(cy, 110.0));
        let nose = l.robot(Pose::new(0, 0, Heading::North))[0];
        assert!(close(nose.0, 60.0) && nose.1 < 110.0);
        let east = l.robot(Pose::new(0, 0, Heading::East))[0];
        assert!(east.0 > 60.0 && close(east.1, 110.0));
        // Every corner of the arrow stays inside its tile.
        for h in Heading::ALL {
            for (x, y) in l.robot(Pose::new(7, 7, h)) {
                let r = l.tile_rect(Pos::new(7, 7));
                assert!(x > r.x && x < r.x + r.w && y > r.y && y < r.y + r.h);
            }
        }
        let [s1, s2] = l.sonars();
        assert!(s1.y + s1.h <= l.top && s1.x > l.left);
        let g = l.grid();
        assert!(s2.x >= g.x + g.w && s2.y > l.top + 7.0 * l.tile);
        let path = l.path(Some(Pos::new(0, 0)), &[Pos::new(1, 0), Pos::new(1, 1)]);
        let want = [(60.0, 110.0), (160.0, 110.0), (160.0, 210.0)];
        assert_eq!(path.len(), 3);
        for ((x, y), (wx, wy)) in path.iter().zip(want) {
            assert!(close(*x, wx) && close(*y, wy));
        }
    }

    #[test]
    fn runs_of_one_state_become_one_rectangle() {
        let mut map = TileMap::new(100, 100).expect("size");
        for y in 0..50 {
            for x in 0..100 {
                map.set(Pos::new(x, y), Tile::Cleaned);
            }
        }
        map.set(Pos::new(40, 70), Tile::Obstacle);
        map.set(Pos::new(41, 70), Tile::Detected);
        let scene = Scene::of(&map, 800.0, 800.0);
        // 50 clean rows, 50 uncleaned rows of which one is split in three, and two singles.
        assert_eq!(scene.rect_count(), 50 + 51 + 1 + 1);
        let covered: f64 = scene
            .fills
            .iter()
            .flat_map(|(_, r)| r.iter())
            .map(|r| r.w * r.h)
            .sum();
        let tile = scene.layout.tile;
        assert!(
            close(covered, 10_000.0 * tile * tile),
            "every tile painted once"
        );
        let obstacles = &scene.fills[4];
        assert_eq!(obstacles.0, Tile::Obstacle);
        assert_eq!(obstacles.1, vec![scene.layout.tile_rect(Pos::new(40, 70))]);
        assert!(!scene.grid_lines, "8 px tiles or less: no grid lines");
        assert_eq!(colour(Tile::Cleaned), "#3fa66b");
        let names: Vec<&str> = LEGEND.iter().map(|(_, _, n)| *n).collect();
        assert_eq!(names.len(), 5);
    }
}
