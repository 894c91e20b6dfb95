//! The tile map the cleaner learns as it goes.

use crate::geom::{Heading, Pos};
use serde::{Deserialize, Serialize};

/// The largest width or height of a map, in tiles.
pub const MAX_SIDE: u16 = 256;

/// What the cleaner knows about one tile.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Tile {
    /// `0`: not cleaned yet (and, as far as the cleaner knows, free).
    #[serde(rename = "0")]
    Uncleaned,
    /// `1`: the robot has been on it.
    #[serde(rename = "1")]
    Cleaned,
    /// `t`: a forward move into it was blocked once; avoided until the recheck round.
    #[serde(rename = "t")]
    Detected,
    /// `p`: a detected tile being tried again in the recheck round.
    #[serde(rename = "p")]
    Rechecking,
    /// `x`: blocked again when rechecked; an obstacle.
    #[serde(rename = "x")]
    Obstacle,
}

impl Tile {
    /// The tile's letter in map files and the 2018 design.
    pub const fn letter(self) -> char {
        match self {
            Tile::Uncleaned => '0',
            Tile::Cleaned => '1',
            Tile::Detected => 't',
            Tile::Rechecking => 'p',
            Tile::Obstacle => 'x',
        }
    }

    pub const fn from_letter(c: char) -> Option<Tile> {
        match c {
            '0' => Some(Tile::Uncleaned),
            '1' => Some(Tile::Cleaned),
            't' => Some(Tile::Detected),
            'p' => Some(Tile::Rechecking),
            'x' => Some(Tile::Obstacle),
            _ => None,
        }
    }

    /// Whether the tile is, or may be, an obstacle.
    pub const fn is_blocked(self) -> bool {
        matches!(self, Tile::Detected | Tile::Rechecking | Tile::Obstacle)
    }
}

/// A width or height outside `1..=MAX_SIDE`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("a map is 1 to {MAX_SIDE} tiles on each side, not {width}×{height}")]
pub struct SizeError {
    pub width: usize,
    pub height: usize,
}

/// A `width`×`height` grid of tiles. The start tile is (0,0), top-left; the end tile is
/// (width-1, height-1), bottom-right.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(into = "MapRepr", try_from = "MapRepr")]
pub struct TileMap {
    width: u16,
    height: u16,
    tiles: Vec<Tile>,
}

impl TileMap {
    /// A map with every tile [`Tile::Uncleaned`].
    pub fn new(width: usize, height: usize) -> Result<Self, SizeError> {
        let side = 1..=usize::from(MAX_SIDE);
        if !side.contains(&width) || !side.contains(&height) {
            return Err(SizeError { width, height });
        }
        Ok(TileMap {
            width: width as u16,
            height: height as u16,
            tiles: vec![Tile::Uncleaned; width * height],
        })
    }

    pub fn width(&self) -> u16 {
        self.width
    }

    pub fn height(&self) -> u16 {
        self.height
    }

    /// Number of tiles.
    pub fn len(&self) -> usize {
        self.tiles.len()
    }

    /// Never true: a map has at least one tile.
    pub fn is_empty(&self) -> bool {
        self.tiles.is_empty()
    }

    /// The start-point, top-left, where sonar1 sees the robot.
    pub fn start(&self) -> Pos {
        Pos::new(0, 0)
    }

    /// The end-point, bottom-right, where sonar2 sees the robot.
    pub fn end(&self) -> Pos {
        Pos::new(self.width - 1, self.height - 1)
    }

    pub fn contains(&self, pos: Pos) -> bool {
        pos.x < self.width && pos.y < self.height
    }

    /// The index of `pos` in row-major order. `pos` must be on the map.
    pub fn index(&self, pos: Pos) -> usize {
        usize::from(pos.y) * usize::from(self.width) + usize::from(pos.x)
    }

    /// The position at a row-major index.
    pub fn pos(&self, index: usize) -> Pos {
        let w = usize::from(self.width);
        Pos::new((index % w) as u16, (index / w) as u16)
    }

    /// The tile at `pos`, or `None` off the map.
    pub fn get(&self, pos: Pos) -> Option<Tile> {
        self.contains(pos).then(|| self.tiles[self.index(pos)])
    }

    /// Sets the tile at `pos` and returns what it was; `None` (and no change) off the map.
    pub fn set(&mut self, pos: Pos, tile: Tile) -> Option<Tile> {
        if !self.contains(pos) {
            return None;
        }
        let i = self.index(pos);
        Some(std::mem::replace(&mut self.tiles[i], tile))
    }

    /// Sets every tile to `tile`.
    pub fn fill(&mut self, tile: Tile) {
        self.tiles.fill(tile);
    }

    /// The tile one step from `pos` towards `heading`, if it is on the map.
    pub fn neighbor(&self, pos: Pos, heading: Heading) -> Option<Pos> {
        pos.step(heading, self.width, self.height)
    }

    /// The tiles in row-major order.
    pub fn tiles(&self) -> &[Tile] {
        &self.tiles
    }

    /// Every position with its tile, row by row.
    pub fn iter(&self) -> impl Iterator<Item = (Pos, Tile)> + '_ {
        self.tiles
            .iter()
            .enumerate()
            .map(|(i, &t)| (self.pos(i), t))
    }

    pub fn count(&self, tile: Tile) -> usize {
        self.tiles.iter().filter(|&&t| t == tile).count()
    }

    /// The map as it is saved after a completed run: every tile that is or may be an obstacle
    /// becomes `x`, every other tile `0`.
    pub fn to_saved(&self) -> TileMap {
        TileMap {
            width: self.width,
            height: self.height,
            tiles: self
                .tiles
                .iter()
                .map(|t| {
                    if t.is_blocked() {
                        Tile::Obstacle
                    } else {
                        Tile::Uncleaned
                    }
                })
                .collect(),
        }
    }

    /// One string of tile letters per row, top row first.
    pub fn rows(&self) -> impl Iterator<Item = String> + '_ {
        self.tiles
            .chunks(usize::from(self.width))
            .map(|row| row.iter().map(|t| t.letter()).collect())
    }
}

/// How a map travels in JSON: its size and one string per row, so a browser can read it at a
/// glance and a malformed one is rejected on the way in.
#[derive(Serialize, Deserialize)]
struct MapRepr {
    width: u16,
    height: u16,
    rows: Vec<String>,
}

impl From<TileMap> for MapRepr {
    fn from(map: TileMap) -> Self {
        MapRepr {
            width: map.width,
            height: map.height,
            rows: map.rows().collect(),
        }
    }
}

/// A JSON map whose rows do not match its size or hold a letter that is no tile.
#[derive(Debug, thiserror::Error)]
pub enum MapReprError {
    #[error(transparent)]
    Size(#[from] SizeError),
    #[error("expected {expected} rows, found {found}")]
    RowCount { expected: usize, found: usize },
    #[error("row {row}: expected {expected} tiles, found {found}")]
    RowLength {
        row: usize,
        expected: usize,
        found: usize,
    },
    #[error("row {row}, column {column}: {found:?} is not a tile (0, 1, t, p, x)")]
    Letter {
        row: usize,
        column: usize,
        found: char,
    },
}

impl TryFrom<MapRepr> for TileMap {
    type Error = MapReprError;

    fn try_from(repr: MapRepr) -> Result<Self, Self::Error> {
        let mut map = TileMap::new(usize::from(repr.width), usize::from(repr.height))?;
        if repr.rows.len() != usize::from(repr.height) {
            return Err(MapReprError::RowCount {
                expected: usize::from(repr.height),
                found: repr.rows.len(),
            });
        }
        let mut i = 0;
        for (row, text) in repr.rows.iter().enumerate() {
            let found = text.chars().count();
            if found != usize::from(repr.width) {
                return Err(MapReprError::RowLength {
                    row,
                    expected: usize::from(repr.width),
                    found,
                });
            }
            for (column, c) in text.chars().enumerate() {
                map.tiles[i] = Tile::from_letter(c).ok_or(MapReprError::Letter {
                    row,
                    column,
                    found: c,
                })?;
                i += 1;
            }
        }
        Ok(map)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_bounded() {
        assert!(TileMap::new(0, 5).is_err());
        assert!(TileMap::new(5, 257).is_err());
        assert!(TileMap::new(256, 256).is_ok());
        assert!(TileMap::new(1, 1).is_ok());
    }

    #[test]
    fn start_and_end_are_opposite_corners() {
        let map = TileMap::new(5, 3).unwrap();
        assert_eq!(map.start(), Pos::new(0, 0));
        assert_eq!(map.end(), Pos::new(4, 2));
        assert_eq!(map.pos(map.index(Pos::new(3, 2))), Pos::new(3, 2));
    }

    #[test]
    fn saved_map_keeps_only_obstacles() {
        let mut map = TileMap::new(3, 1).unwrap();
        map.set(Pos::new(0, 0), Tile::Cleaned);
        map.set(Pos::new(1, 0), Tile::Rechecking);
        map.set(Pos::new(2, 0), Tile::Obstacle);
        assert_eq!(map.to_saved().rows().collect::<Vec<_>>(), vec!["0xx"]);
    }

    #[test]
    fn json_round_trips_and_rejects_bad_rows() {
        let mut map = TileMap::new(3, 2).unwrap();
        map.set(Pos::new(1, 1), Tile::Detected);
        let json = serde_json::to_string(&map).unwrap();
        assert_eq!(json, r#"{"width":3,"height":2,"rows":["000","0t0"]}"#);
        assert_eq!(serde_json::from_str::<TileMap>(&json).unwrap(), map);
        for bad in [
            r#"{"width":3,"height":2,"rows":["000"]}"#,
            r#"{"width":3,"height":1,"rows":["00"]}"#,
            r#"{"width":3,"height":1,"rows":["0q0"]}"#,
            r#"{"width":0,"height":1,"rows":[""]}"#,
        ] {
            assert!(serde_json::from_str::<TileMap>(bad).is_err(), "{bad}");
        }
    }
}
