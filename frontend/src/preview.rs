//! The map preview: the path the cleaner would take over the saved map, worked out in the
//! browser by the very cleaner the gateway runs (`shared`, compiled to wasm).
//!
//! With a saved map it is the next run's route: the cleaner starts from that map, plans over
//! the floor it knows and tries each saved obstacle once where the route passes it. The saved
//! map is taken as the truth: its obstacles are fixed, everything else is free. Without one it
//! is a first run over an empty room.
//!
//! On a large saved map the cleaner's look-ahead makes that run slow to work out in wasm (about
//! 1.6 s for 40×40 on a desktop), so the console works it out in slices of about a frame
//! ([`Working::advance`]), showing how far it has got, and the page stays responsive.

use shared::sim::{self, Cell, Room};
use shared::{Action, Heading, Outcome, Pos, Pose, TileMap};

#[derive(Clone, Debug, PartialEq)]
pub struct Preview {
    /// What is drawn under the path: the saved map.
    pub map: TileMap,
    /// The tiles the robot drives over, in order, from the start tile.
    pub path: Vec<Pos>,
    pub actions: usize,
    pub forward: usize,
    pub turns: usize,
    /// Forward moves into obstacles: on a second run, the saved obstacles tried.
    pub bumps: usize,
    pub outcome: Outcome,
    /// Whether this is a second run, from the saved map.
    pub second_run: bool,
}

/// A preview being worked out a few actions at a time: on a large saved map the cleaner's
/// look-ahead takes seconds in a phone's browser, and its only thread must keep drawing.
#[derive(Debug)]
pub struct Working {
    drive: sim::Drive,
    room: Room,
    map: TileMap,
    second_run: bool,
    reachable: usize,
}

impl Working {
    /// The cleaner's run over `saved` (or an empty `width`×`height` room), not started yet.
    pub fn new(saved: Option<&TileMap>, width: u16, height: u16) -> Result<Working, String> {
        let map = match saved {
            Some(map) => map.clone(),
            None => {
                TileMap::new(usize::from(width), usize::from(height)).map_err(|e| e.to_string())?
            }
        };
        let room = Room::from_saved(&map);
        let limit = shared::sweep::action_limit(map.width(), map.height());
        let drive = sim::Drive::of(&room, saved.cloned(), limit).map_err(|e| e.to_string())?;
        let reachable = room.reachable().iter().filter(|&&r| r).count();
        Ok(Working {
            drive,
            room,
            map,
            second_run: saved.is_some(),
            reachable,
        })
    }

    /// Tiles cleaned so far, and how many there are to clean.
    pub fn progress(&self) -> (usize, usize) {
        (self.drive.cleaned(), self.reachable)
    }

    /// Drives up to `actions` more actions; the preview once the run has finished.
    pub fn advance(&mut self, actions: usize) -> Option<Result<Preview, String>> {
        for _ in 0..actions {
            match self.drive.step(|cleaner, input| cleaner.handle(input)) {
                Ok(None) => {}
                Ok(Some(report)) => return Some(Ok(self.preview(&report))),
                Err(e) => return Some(Err(e.to_string())),
            }
        }
        None
    }

    fn preview(&self, report: &sim::Report) -> Preview {
        let (w, h) = (self.map.width(), self.map.height());
        let mut pose = Pose::new(0, 0, Heading::North);
        let mut path = vec![pose.pos];
        for action in &report.actions {
            if *action == Action::Forward {
                // A bump leaves the robot where it was; the room says which forwards were
                // blocked only through the cleaner, so follow the cleaner's own idea of the pose.
                if let Some(next) = pose.after(*action, w, h) {
                    if self.room.cell(next.pos) == Cell::Fixed {
                        continue;
                    }
                    pose = next;
                    path.push(pose.pos);
                }
            } else if let Some(next) = pose.after(*action, w, h) {
                pose = next;
            }
        }
        Preview {
            map: self.map.clone(),
            path,
            actions: report.actions.len(),
            forward: report.forward,
            turns: report.turns,
            bumps: report.bumps,
            outcome: report.outcome,
            second_run: self.second_run,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::mapfile;

    /// The preview worked out in slices of a few actions, as the console does.
    fn coverage(saved: Option<&TileMap>, width: u16, height: u16) -> Result<Preview, String> {
        let mut working = Working::new(saved, width, height)?;
        let mut last = (0, 0);
        loop {
            if let Some(done) = working.advance(7) {
                return done;
            }
            let now = working.progress();
            assert!(now.0 >= last.0 && now.0 <= now.1, "{last:?} then {now:?}");
            last = now;
        }
    }

    #[test]
    fn an_empty_room_is_swept_in_lanes_to_the_end_point() {
        let p = coverage(None, 8, 8).expect("preview");
        assert!(!p.second_run);
        assert_eq!(p.actions, 87);
        assert_eq!(p.outcome, Outcome::Completed);
        assert_eq!(p.path.first(), Some(&Pos::new(0, 0)));
        assert_eq!(p.path.last(), Some(&Pos::new(7, 7)));
        // Every step of the path moves to a neighbouring tile.
        for pair in p.path.windows(2) {
            assert_eq!(pair[0].manhattan(pair[1]), 1);
        }
        let mut seen = std::collections::HashSet::new();
        seen.extend(p.path.iter().copied());
        assert_eq!(seen.len(), 64);
    }

    #[test]
    fn a_saved_map_is_driven_around_and_its_obstacles_rechecked_once() {
        let text = "ddr-map v1 4x3\n0000\n0xx0\n0000\n";
        let saved = mapfile::parse(text).expect("map");
        let p = coverage(Some(&saved), 4, 3).expect("preview");
        assert!(p.second_run);
        assert_eq!(p.outcome, Outcome::Completed);
        assert_eq!(p.bumps, 2, "each saved obstacle is tried once");
        assert!(!p.path.contains(&Pos::new(1, 1)));
        assert!(!p.path.contains(&Pos::new(2, 1)));
        for pair in p.path.windows(2) {
            assert_eq!(pair[0].manhattan(pair[1]), 1);
        }
        assert_eq!(p.path.last(), Some(&Pos::new(3, 2)));
        assert!(coverage(None, 0, 3).is_err());
    }
}
