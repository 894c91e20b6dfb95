//! A room whose truth is known, to run the cleaner against without a robot.
//!
//! A room is text: one line per row, top row first; `.` a free tile, `#` a fixed obstacle,
//! `m` a mobile obstacle that blocks the first forward move into it and is then gone. The
//! start (top-left) and end (bottom-right) tiles must be free.
//!
//! ```text
//! ....
//! .#m.
//! ....
//! ```
//!
//! [`run`] steps a [`Cleaner`] through a whole run against such a room, the way the 2018 tests
//! stepped theirs, but instantly, and reports what happened.

use crate::cleaner::{Cleaner, CleanerError, Input, Outcome, Output};
use crate::geom::{Action, Heading, Pos, Pose};
use crate::map::{SizeError, Tile, TileMap, MAX_SIDE};
use crate::mapfile::numbered_lines;
use serde::Serialize;
use std::collections::VecDeque;

/// What really stands on a tile.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cell {
    Free,
    Fixed,
    /// A mobile obstacle; `present` until it has blocked one move.
    Mobile {
        present: bool,
    },
}

/// The ground truth of a room.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Room {
    width: u16,
    height: u16,
    cells: Vec<Cell>,
}

/// Why a room's text does not parse, and where: `line` and `column` count from 1.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("line {line}, column {column}: {kind}")]
pub struct RoomError {
    pub line: usize,
    pub column: usize,
    pub kind: RoomErrorKind,
}

#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum RoomErrorKind {
    #[error("the room is empty")]
    Empty,
    #[error("{0:?} is not a tile (`.` free, `#` obstacle, `m` mobile obstacle)")]
    BadTile(char),
    #[error("the row has {found} tiles, the first row has {expected}")]
    RowLength { expected: usize, found: usize },
    #[error(transparent)]
    Size(#[from] SizeError),
    #[error("the start tile (top-left) must be free")]
    StartBlocked,
    #[error("the end tile (bottom-right) must be free")]
    EndBlocked,
}

impl Room {
    /// Parses a room from its text.
    pub fn parse(text: &str) -> Result<Room, RoomError> {
        let err = |line, column, kind| RoomError { line, column, kind };
        let lines = numbered_lines(text);
        let Some(&(first_line, first)) = lines.first() else {
            return Err(err(1, 1, RoomErrorKind::Empty));
        };
        let width = first.chars().count();
        if width == 0 || width > usize::from(MAX_SIDE) || lines.len() > usize::from(MAX_SIDE) {
            let size = SizeError {
                width,
                height: lines.len(),
            };
            return Err(err(first_line, 1, size.into()));
        }
        let mut cells = Vec::with_capacity(width * lines.len());
        for &(line, row) in &lines {
            let mut found = 0;
            for (x, c) in row.chars().enumerate() {
                let cell = match c {
                    '.' => Cell::Free,
                    '#' => Cell::Fixed,
                    'm' => Cell::Mobile { present: true },
                    other => return Err(err(line, x + 1, RoomErrorKind::BadTile(other))),
                };
                if x < width {
                    cells.push(cell);
                }
                found += 1;
            }
            if found != width {
                return Err(err(
                    line,
                    found.min(width) + 1,
                    RoomErrorKind::RowLength {
                        expected: width,
                        found,
                    },
                ));
            }
        }
        let room = Room {
            width: width as u16,
            height: lines.len() as u16,
            cells,
        };
        if room.cell(room.start()) != Cell::Free {
            return Err(err(first_line, 1, RoomErrorKind::StartBlocked));
        }
        if room.cell(room.end()) != Cell::Free {
            let (line, _) = lines[lines.len() - 1];
            return Err(err(line, width, RoomErrorKind::EndBlocked));
        }
        Ok(room)
    }

    /// The room a saved map describes: its obstacles fixed, every other tile free, the start
    /// and end tiles free.
    pub fn from_saved(map: &TileMap) -> Room {
        let mut cells: Vec<Cell> = map
            .tiles()
            .iter()
            .map(|&t| {
                if t == Tile::Obstacle {
                    Cell::Fixed
                } else {
                    Cell::Free
                }
            })
            .collect();
        cells[0] = Cell::Free;
        if let Some(last) = cells.last_mut() {
            *last = Cell::Free;
        }
        Room {
            width: map.width(),
            height: map.height(),
            cells,
        }
    }

    /// A room from its cells in row-major order. The start and end cells are made free.
    pub fn from_cells(
        width: usize,
        height: usize,
        mut cells: Vec<Cell>,
    ) -> Result<Room, SizeError> {
        TileMap::new(width, height)?;
        cells.resize(width * height, Cell::Free);
        cells[0] = Cell::Free;
        cells[width * height - 1] = Cell::Free;
        Ok(Room {
            width: width as u16,
            height: height as u16,
            cells,
        })
    }

    pub fn width(&self) -> u16 {
        self.width
    }

    pub fn height(&self) -> u16 {
        self.height
    }

    pub fn start(&self) -> Pos {
        Pos::new(0, 0)
    }

    pub fn end(&self) -> Pos {
        Pos::new(self.width - 1, self.height - 1)
    }

    fn index(&self, pos: Pos) -> usize {
        usize::from(pos.y) * usize::from(self.width) + usize::from(pos.x)
    }

    pub fn cell(&self, pos: Pos) -> Cell {
        self.cells[self.index(pos)]
    }

    /// The tiles a robot could ever stand on: reachable from the start through every tile that
    /// is not a fixed obstacle (mobile obstacles go away), by flood fill.
    pub fn reachable(&self) -> Vec<bool> {
        let mut seen = vec![false; self.cells.len()];
        let mut queue = VecDeque::from([self.start()]);
        seen[0] = true;
        while let Some(pos) = queue.pop_front() {
            for h in Heading::ALL {
                if let Some(next) = pos.step(h, self.width, self.height) {
                    let i = self.index(next);
                    if !seen[i] && self.cells[i] != Cell::Fixed {
                        seen[i] = true;
                        queue.push_back(next);
                    }
                }
            }
        }
        seen
    }

    /// Tries a forward move from `from`: whether the robot moved. A mobile obstacle blocks
    /// once, then leaves.
    fn forward(&mut self, from: Pose) -> Option<Pos> {
        let next = from.pos.step(from.heading, self.width, self.height)?;
        let i = self.index(next);
        match self.cells[i] {
            Cell::Free | Cell::Mobile { present: false } => Some(next),
            Cell::Fixed => None,
            Cell::Mobile { present: true } => {
                self.cells[i] = Cell::Mobile { present: false };
                None
            }
        }
    }

    /// The room as text, in the format [`Room::parse`] reads.
    pub fn render(&self) -> String {
        let mut out = String::new();
        for row in self.cells.chunks(usize::from(self.width)) {
            for c in row {
                out.push(match c {
                    Cell::Free | Cell::Mobile { present: false } => '.',
                    Cell::Fixed => '#',
                    Cell::Mobile { present: true } => 'm',
                });
            }
            out.push('\n');
        }
        out
    }
}

/// What a simulated run did.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub width: u16,
    pub height: u16,
    /// Tiles reachable from the start in the ground truth.
    pub reachable_tiles: usize,
    pub cleaned_tiles: usize,
    /// Every action sent to the robot, in order.
    pub actions: Vec<Action>,
    pub forward: usize,
    pub turns: usize,
    pub backups: usize,
    /// Forward moves that were blocked.
    pub bumps: usize,
    pub outcome: Outcome,
    /// Where the robot stopped, as `[x, y]`.
    pub end_tile: [u16; 2],
    /// Whether the end-point is reachable in the ground truth.
    pub end_reachable: bool,
    /// Cleaned tiles that the ground truth says cannot be reached: always 0 for a sound cleaner.
    pub cleaned_unreachable: usize,
    /// The learned map at the end.
    #[serde(skip)]
    pub map: TileMap,
    /// The map to save, when the run completed.
    #[serde(skip)]
    pub saved: Option<TileMap>,
}

/// A run that went wrong.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Size(#[from] SizeError),
    #[error("the cleaner refused an input: {0}")]
    Cleaner(#[from] CleanerError),
    #[error("the run did not finish within {0} actions")]
    TooLong(usize),
    #[error("the cleaner drove the robot off the grid at {0:?}")]
    OffGrid(Pose),
    #[error("the cleaner's pose {cleaner:?} differs from the robot's {robot:?}")]
    PoseMismatch { cleaner: Pose, robot: Pose },
}

/// Runs a cleaner over `room` from start to finish, starting from `saved` if given. `handle`
/// passes each input to the cleaner (the binary wraps it to time the planning). The run fails
/// if it takes more than `max_actions` actions.
pub fn run(
    room: &Room,
    saved: Option<TileMap>,
    max_actions: usize,
    handle: impl FnMut(&mut Cleaner, Input) -> Result<Vec<Output>, CleanerError>,
) -> Result<Report, SimError> {
    Drive::of(room, saved, max_actions)?.to_end(handle)
}

/// A run of [`run`] taken one action at a time, so a caller that must not block for long (the
/// console's preview, on the browser's only thread) can stop between actions and go on later.
#[derive(Debug)]
pub struct Drive {
    room: Room,
    cleaner: Cleaner,
    robot: Pose,
    actions: Vec<Action>,
    bumps: usize,
    max_actions: usize,
    /// The saved map to start from, until the run has started.
    start: Option<Option<TileMap>>,
    /// What the cleaner said to the last input.
    outputs: Vec<Output>,
}

impl Drive {
    /// A run over `room` by `cleaner` (idle, sized for the room), from `saved` if given, failing
    /// past `max_actions` actions. Nothing happens until the first [`Drive::step`].
    pub fn new(room: &Room, cleaner: Cleaner, saved: Option<TileMap>, max_actions: usize) -> Self {
        Drive {
            room: room.clone(),
            cleaner,
            robot: Pose::new(0, 0, Heading::North),
            actions: Vec::new(),
            bumps: 0,
            max_actions,
            start: Some(saved),
            outputs: Vec::new(),
        }
    }

    /// [`Drive::new`] with a new cleaner sized for `room`.
    pub fn of(room: &Room, saved: Option<TileMap>, max_actions: usize) -> Result<Self, SimError> {
        let cleaner = Cleaner::new(usize::from(room.width), usize::from(room.height))?;
        Ok(Drive::new(room, cleaner, saved, max_actions))
    }

    /// How many tiles the cleaner has cleaned so far.
    pub fn cleaned(&self) -> usize {
        self.cleaner.map().count(Tile::Cleaned)
    }

    /// Steps the run to its end.
    pub fn to_end(
        mut self,
        mut handle: impl FnMut(&mut Cleaner, Input) -> Result<Vec<Output>, CleanerError>,
    ) -> Result<Report, SimError> {
        loop {
            if let Some(report) = self.step(&mut handle)? {
                return Ok(report);
            }
        }
    }

    /// Passes the cleaner one input (the start, or what its last action did) through `handle`;
    /// the report once the run has finished.
    pub fn step(
        &mut self,
        mut handle: impl FnMut(&mut Cleaner, Input) -> Result<Vec<Output>, CleanerError>,
    ) -> Result<Option<Report>, SimError> {
        if let Some(saved) = self.start.take() {
            self.outputs = handle(&mut self.cleaner, Input::Start { saved })?;
        }
        let (w, h) = (self.room.width, self.room.height);
        let mut next = None;
        let mut finished = None;
        for output in self.outputs.drain(..) {
            match output {
                Output::Act(action) => next = Some(action),
                Output::Finished { outcome, saved } => finished = Some((outcome, saved)),
                Output::Tile { .. } | Output::Pose(_) => {}
            }
        }
        if let Some((outcome, saved)) = finished {
            return Ok(Some(self.report(outcome, saved)));
        }
        let Some(action) = next else {
            // A running cleaner always asks for an action or finishes.
            return Err(SimError::TooLong(self.actions.len()));
        };
        if self.actions.len() >= self.max_actions {
            return Err(SimError::TooLong(self.max_actions));
        }
        self.actions.push(action);
        let robot = self.robot;
        let input = match action {
            Action::Forward => match self.room.forward(robot) {
                Some(pos) => {
                    self.robot.pos = pos;
                    Input::Done
                }
                None if robot.pos.step(robot.heading, w, h).is_none() => {
                    return Err(SimError::OffGrid(robot))
                }
                None => {
                    self.bumps += 1;
                    Input::Blocked
                }
            },
            other => {
                self.robot = robot.after(other, w, h).unwrap_or(robot);
                Input::Done
            }
        };
        self.outputs = handle(&mut self.cleaner, input)?;
        if self.cleaner.pose() != self.robot {
            return Err(SimError::PoseMismatch {
                cleaner: self.cleaner.pose(),
                robot: self.robot,
            });
        }
        Ok(None)
    }

    fn report(&mut self, outcome: Outcome, saved: Option<TileMap>) -> Report {
        let room = &self.room;
        let reachable = room.reachable();
        let map = self.cleaner.map().clone();
        let actions = std::mem::take(&mut self.actions);
        let count = |a: Action| actions.iter().filter(|&&x| x == a).count();
        let cleaned_unreachable = map
            .tiles()
            .iter()
            .zip(&reachable)
            .filter(|&(&t, &r)| t == Tile::Cleaned && !r)
            .count();
        Report {
            width: room.width,
            height: room.height,
            reachable_tiles: reachable.iter().filter(|&&r| r).count(),
            cleaned_tiles: map.count(Tile::Cleaned),
            forward: count(Action::Forward),
            turns: count(Action::TurnLeft) + count(Action::TurnRight),
            backups: count(Action::BackUp),
            bumps: self.bumps,
            outcome,
            end_tile: [self.robot.pos.x, self.robot.pos.y],
            end_reachable: reachable[room.index(room.end())],
            cleaned_unreachable,
            actions,
            map,
            saved,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_renders() {
        let room = Room::parse("....\n.#m.\n....\n").unwrap();
        assert_eq!((room.width(), room.height()), (4, 3));
        assert_eq!(room.cell(Pos::new(1, 1)), Cell::Fixed);
        assert_eq!(room.cell(Pos::new(2, 1)), Cell::Mobile { present: true });
        assert_eq!(room.render(), "....\n.#m.\n....\n");
    }

    #[test]
    fn errors_point_at_the_fault() {
        let e = |t: &str| {
            let e = Room::parse(t).unwrap_err();
            (e.line, e.column, e.kind)
        };
        assert_eq!(e(""), (1, 1, RoomErrorKind::Empty));
        assert_eq!(e("...\n.?.\n"), (2, 2, RoomErrorKind::BadTile('?')));
        assert_eq!(
            e("...\n..\n"),
            (
                2,
                3,
                RoomErrorKind::RowLength {
                    expected: 3,
                    found: 2
                }
            )
        );
        assert_eq!(e("#..\n...\n"), (1, 1, RoomErrorKind::StartBlocked));
        assert_eq!(e("...\n..m\n"), (2, 3, RoomErrorKind::EndBlocked));
        assert!(matches!(
            e(&".".repeat(300)),
            (1, 1, RoomErrorKind::Size(_))
        ));
    }
}
