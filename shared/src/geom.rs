//! Positions on the tile grid, headings, poses and the robot's actions.

use serde::{Deserialize, Serialize};

/// A tile's column `x` (0 at the left wall) and row `y` (0 at the top wall).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Pos {
    pub x: u16,
    pub y: u16,
}

impl Pos {
    pub const fn new(x: u16, y: u16) -> Self {
        Pos { x, y }
    }

    /// The tile one step towards `heading`, if it is on a `width`×`height` grid.
    pub fn step(self, heading: Heading, width: u16, height: u16) -> Option<Pos> {
        let (dx, dy) = heading.delta();
        let x = i32::from(self.x) + dx;
        let y = i32::from(self.y) + dy;
        (x >= 0 && y >= 0 && x < i32::from(width) && y < i32::from(height))
            .then(|| Pos::new(x as u16, y as u16))
    }

    /// Manhattan distance: a lower bound on the forward moves between two tiles.
    pub fn manhattan(self, other: Pos) -> u32 {
        u32::from(self.x.abs_diff(other.x)) + u32::from(self.y.abs_diff(other.y))
    }
}

/// Where the robot faces. North is the top wall (decreasing `y`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Heading {
    #[serde(rename = "N")]
    North,
    #[serde(rename = "E")]
    East,
    #[serde(rename = "S")]
    South,
    #[serde(rename = "W")]
    West,
}

impl Heading {
    /// Clockwise from north; the order matches [`Heading::index`].
    pub const ALL: [Heading; 4] = [Heading::North, Heading::East, Heading::South, Heading::West];

    pub const fn index(self) -> usize {
        self as usize
    }

    pub const fn from_index(i: usize) -> Heading {
        Heading::ALL[i & 3]
    }

    /// The heading after a 90° turn to the left.
    pub const fn left(self) -> Heading {
        Heading::from_index(self.index() + 3)
    }

    /// The heading after a 90° turn to the right.
    pub const fn right(self) -> Heading {
        Heading::from_index(self.index() + 1)
    }

    pub const fn opposite(self) -> Heading {
        Heading::from_index(self.index() + 2)
    }

    /// The grid step of one forward move: north is `(0, -1)`.
    pub const fn delta(self) -> (i32, i32) {
        match self {
            Heading::North => (0, -1),
            Heading::East => (1, 0),
            Heading::South => (0, 1),
            Heading::West => (-1, 0),
        }
    }

    /// The fewest 90° turns that bring `self` round to `to`.
    pub const fn turns_to(self, to: Heading) -> u32 {
        match (to.index() + 4 - self.index()) & 3 {
            0 => 0,
            2 => 2,
            _ => 1,
        }
    }

    pub const fn letter(self) -> char {
        match self {
            Heading::North => 'N',
            Heading::East => 'E',
            Heading::South => 'S',
            Heading::West => 'W',
        }
    }
}

/// The robot's state on the grid: the tile it stands on and where it faces.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Pose {
    pub pos: Pos,
    pub heading: Heading,
}

impl Pose {
    pub const fn new(x: u16, y: u16, heading: Heading) -> Self {
        Pose {
            pos: Pos::new(x, y),
            heading,
        }
    }

    /// The pose after `action` succeeds on a `width`×`height` grid; `None` if a forward move
    /// would leave the grid. A back-up only realigns the robot on its tile after a bump, so it
    /// leaves the pose as it was.
    pub fn after(self, action: Action, width: u16, height: u16) -> Option<Pose> {
        match action {
            Action::Forward => self.pos.step(self.heading, width, height).map(|pos| Pose {
                pos,
                heading: self.heading,
            }),
            Action::TurnLeft => Some(Pose {
                heading: self.heading.left(),
                ..self
            }),
            Action::TurnRight => Some(Pose {
                heading: self.heading.right(),
                ..self
            }),
            Action::BackUp => Some(self),
        }
    }
}

/// One thing the cleaner asks the robot to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Action {
    /// Move forward one tile.
    Forward,
    /// Turn 90° left in place.
    TurnLeft,
    /// Turn 90° right in place.
    TurnRight,
    /// After a blocked forward move: back up by what was moved, to realign with the tile grid.
    BackUp,
}

impl Action {
    /// A one-letter name, for compact logs and reports.
    pub const fn letter(self) -> char {
        match self {
            Action::Forward => 'F',
            Action::TurnLeft => 'L',
            Action::TurnRight => 'R',
            Action::BackUp => 'B',
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turns_compose() {
        for h in Heading::ALL {
            assert_eq!(h.left().right(), h);
            assert_eq!(h.right().right(), h.opposite());
            assert_eq!(h.turns_to(h), 0);
            assert_eq!(h.turns_to(h.left()), 1);
            assert_eq!(h.turns_to(h.right()), 1);
            assert_eq!(h.turns_to(h.opposite()), 2);
        }
        assert_eq!(Heading::North.right(), Heading::East);
    }

    #[test]
    fn steps_stay_on_the_grid() {
        assert_eq!(Pos::new(0, 0).step(Heading::North, 3, 3), None);
        assert_eq!(Pos::new(0, 0).step(Heading::West, 3, 3), None);
        assert_eq!(
            Pos::new(0, 0).step(Heading::East, 3, 3),
            Some(Pos::new(1, 0))
        );
        assert_eq!(Pos::new(2, 2).step(Heading::South, 3, 3), None);
    }
}
