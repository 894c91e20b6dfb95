//! Ground truth for learned maps under the original physics: which tiles the robot cannot stand
//! on, worked out from the scene alone.
//!
//! The robot is a point there ([`super::original`]), so a tile is an obstacle for it when the
//! tile's centre lies inside a static obstacle's padded box. A cleaner that learns a map of the
//! room should mark exactly those tiles, plus, in a room with moving obstacles, tiles where a
//! mover happened to be in the way; [`tiles_a_mover_can_block`] bounds the latter.

use super::config::{RoomConfig, DEFAULT_MOVING_OBSTACLE_SIDE};
use shared::Pos;

/// The centre of tile `pos` on a grid of `across` × `down` tiles over the floor, in floor units.
fn tile_center(config: &RoomConfig, across: u16, down: u16, pos: Pos) -> (f64, f64) {
    let width = config.floor.size.x / f64::from(across.max(1));
    let depth = config.floor.size.y / f64::from(down.max(1));
    (
        (f64::from(pos.x) + 0.5) * width,
        (f64::from(pos.y) + 0.5) * depth,
    )
}

fn tiles(across: u16, down: u16) -> impl Iterator<Item = Pos> {
    (0..down).flat_map(move |y| (0..across).map(move |x| Pos::new(x, y)))
}

/// The tiles, row by row, whose centre the robot's centre cannot stand on because a static
/// obstacle's box, padded by `physics.obstaclePadding` on every side, holds it. The tile grid is
/// `across` × `down` tiles over the floor (24 units and 8 tiles: 3-unit tiles).
pub fn tiles_blocked_by_static_obstacles(config: &RoomConfig, across: u16, down: u16) -> Vec<Pos> {
    let floor = config.floor.size;
    let padding = config.physics.obstacle_padding;
    tiles(across, down)
        .filter(|&pos| {
            let (x, y) = tile_center(config, across, down, pos);
            config.static_obstacles.iter().any(|o| {
                let reach_x = o.size.x * floor.x / 2.0 + padding;
                let reach_y = o.size.y * floor.y / 2.0 + padding;
                (x - o.center_position.x * floor.x).abs() < reach_x
                    && (y - o.center_position.y * floor.y).abs() < reach_y
            })
        })
        .collect()
}

/// The tiles, row by row, whose centre some moving obstacle comes within reach of somewhere on
/// its swing: the only tiles it can ever block.
pub fn tiles_a_mover_can_block(config: &RoomConfig, across: u16, down: u16) -> Vec<Pos> {
    let floor = config.floor.size;
    tiles(across, down)
        .filter(|&pos| {
            let (x, y) = tile_center(config, across, down, pos);
            config.moving_obstacles.iter().any(|o| {
                let side = o.size.map_or(DEFAULT_MOVING_OBSTACLE_SIDE, |s| {
                    (s.x * floor.x).max(s.y * floor.y)
                });
                let reach = config.physics.mover_reach * side / 2.0;
                // The swing is a segment through its position, along its axes.
                let (ox, oy) = (o.position.x * floor.x, o.position.y * floor.y);
                let (ax, ay) = (
                    if o.direction_axis.x { o.range } else { 0.0 },
                    if o.direction_axis.y { o.range } else { 0.0 },
                );
                let length_squared = 4.0 * (ax * ax + ay * ay);
                let along = if length_squared > 0.0 {
                    (((x - (ox - ax)) * 2.0 * ax + (y - (oy - ay)) * 2.0 * ay) / length_squared)
                        .clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (cx, cy) = (ox - ax + along * 2.0 * ax, oy - ay + along * 2.0 * ay);
                (x - cx).hypot(y - cy) < reach
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::room::config::{StaticObstacleConfig, Vec2};

    /// A box's centre and size, in floor units.
    type Placed = ((f64, f64), (f64, f64));

    /// The default room's floor and sonars, with only `obstacles` standing on it.
    fn room_with(obstacles: &[Placed]) -> RoomConfig {
        let mut room = RoomConfig::default_room().unwrap();
        room.moving_obstacles.clear();
        room.static_obstacles = obstacles
            .iter()
            .enumerate()
            .map(|(i, &((x, y), (w, d)))| StaticObstacleConfig {
                name: format!("box-{i}"),
                center_position: Vec2 {
                    x: x / 24.0,
                    y: y / 24.0,
                },
                size: Vec2 {
                    x: w / 24.0,
                    y: d / 24.0,
                },
            })
            .collect();
        room
    }

    fn positions(tiles: &[(u16, u16)]) -> Vec<Pos> {
        tiles.iter().map(|&(x, y)| Pos::new(x, y)).collect()
    }

    #[test]
    fn an_empty_room_blocks_no_tile() {
        assert!(tiles_blocked_by_static_obstacles(&room_with(&[]), 8, 8).is_empty());
    }

    #[test]
    fn a_box_one_unit_wide_on_a_tile_blocks_that_tile_only() {
        // Tile (3,2)'s centre is (10.5, 7.5); padded, the box reaches 2.5 units: its
        // neighbours' centres, 3 units away, stay free.
        let room = room_with(&[((10.5, 7.5), (1.0, 1.0))]);
        assert_eq!(
            tiles_blocked_by_static_obstacles(&room, 8, 8),
            positions(&[(3, 2)])
        );
    }

    #[test]
    fn a_box_filling_a_tile_blocks_the_eight_around_it_too() {
        // Padded, it reaches 3.5 units along each axis: the centres 3 units away on either
        // axis, diagonals included, are inside the padded box.
        let room = room_with(&[((10.5, 10.5), (3.0, 3.0))]);
        let mut expected = Vec::new();
        for y in 2..=4 {
            for x in 2..=4 {
                expected.push(Pos::new(x, y));
            }
        }
        assert_eq!(tiles_blocked_by_static_obstacles(&room, 8, 8), expected);
    }

    #[test]
    fn a_table_on_a_tile_corner_blocks_the_four_tiles_it_touches() {
        let room = room_with(&[((12.0, 12.0), (3.0, 2.0))]);
        assert_eq!(
            tiles_blocked_by_static_obstacles(&room, 8, 8),
            positions(&[(3, 3), (4, 3), (3, 4), (4, 4)])
        );
    }

    #[test]
    fn the_default_table_blocks_a_block_of_twelve_tiles() {
        // 6 × 3 units at (9, 10.5), padded to 10 × 7: columns 1–4, rows 2–4.
        let room = RoomConfig::default_room().unwrap();
        let blocked = tiles_blocked_by_static_obstacles(&room, 8, 8);
        assert_eq!(blocked.len(), 12);
        assert!(blocked
            .iter()
            .all(|p| (1..=4).contains(&p.x) && (2..=4).contains(&p.y)));
    }

    #[test]
    fn the_padding_comes_from_the_scene() {
        let mut room = room_with(&[((10.5, 7.5), (1.0, 1.0))]);
        room.physics.obstacle_padding = 3.0;
        assert_eq!(tiles_blocked_by_static_obstacles(&room, 8, 8).len(), 9);
        room.physics.obstacle_padding = 0.0;
        assert_eq!(
            tiles_blocked_by_static_obstacles(&room, 8, 8),
            positions(&[(3, 2)])
        );
    }

    #[test]
    fn a_finer_grid_has_its_own_centres() {
        // 16 tiles of 1.5 units: the box at (10.5, 7.5), padded to ±2.5, holds the centres
        // 8.25 to 12.75 in x (columns 5–8) and 5.25 to 9.75 in y (rows 3–6).
        let room = room_with(&[((10.5, 7.5), (1.0, 1.0))]);
        let blocked = tiles_blocked_by_static_obstacles(&room, 16, 16);
        assert_eq!(blocked.len(), 16);
        assert!(blocked
            .iter()
            .all(|p| (5..=8).contains(&p.x) && (3..=6).contains(&p.y)));
    }

    #[test]
    fn a_mover_can_block_only_tiles_near_its_swing() {
        // The default cat swings along row 5 from x 7.5 to 19.5; it is 3 units wide, so it
        // reaches 4.5 units: rows 4 to 6 from column 1 to 7.
        let room = RoomConfig::default_room().unwrap();
        let tiles = tiles_a_mover_can_block(&room, 8, 8);
        assert!(tiles.contains(&Pos::new(1, 5)));
        assert!(tiles.contains(&Pos::new(7, 5)));
        assert!(tiles.contains(&Pos::new(4, 4)));
        assert!(tiles.contains(&Pos::new(4, 6)));
        assert!(!tiles.contains(&Pos::new(4, 3)));
        assert!(!tiles.contains(&Pos::new(0, 5)));
        assert!(tiles.iter().all(|p| (4..=6).contains(&p.y)));
        assert!(tiles_a_mover_can_block(&room_with(&[]), 8, 8).is_empty());
    }
}
