//! A* over (tile, heading).
//!
//! The robot's state is a tile and a heading, and each of its actions (forward one tile, turn
//! left, turn right) costs one. The planner searches that state space: towards one tile with A*
//! and the heuristic "Manhattan distance plus the fewest turns the heading needs", which never
//! overestimates; towards the nearest of many tiles (the nearest uncleaned one, say) with the
//! same search and a zero heuristic, which is Dijkstra's algorithm.
//!
//! Every buffer lives in the [`Planner`] and is reused, so a plan allocates nothing once the
//! planner has seen a map of that size: the cleaner replans after every bump.

use crate::geom::{Action, Heading, Pos, Pose};
use crate::map::{Tile, TileMap};
const NONE: u32 = u32::MAX;

/// Buckets in the ring of the open set. Every action costs one and moves the heuristic by at
/// most two, so a state is queued at most three above the lowest `f` queued: four buckets hold
/// them all, and the open set needs no heap.
const BUCKETS: usize = 4;

/// A reusable A* search over poses.
#[derive(Clone, Debug, Default)]
pub struct Planner {
    width: u16,
    height: u16,
    /// Best known cost per state; valid only where `stamp` equals `generation`.
    cost: Vec<u32>,
    parent: Vec<u32>,
    stamp: Vec<u32>,
    generation: u32,
    /// The open set by `f` modulo [`BUCKETS`]; entries pack (g, state) into one `u64`. Each
    /// bucket is a stack, so among equal `f` the deepest state, nearest the goal, goes first.
    open: [Vec<u64>; BUCKETS],
    /// Entries in `open`.
    queued: usize,
    path: Vec<Action>,
    expanded: usize,
}

/// The tiles a plan may end on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Goal {
    /// This tile, with any heading.
    Tile(Pos),
    /// The nearest tile (by actions) in this state; ties go to the top-most, then left-most.
    Nearest(Tile),
}

impl Planner {
    pub fn new() -> Self {
        Self::default()
    }

    /// States expanded by the last search: a measure of its work.
    pub fn expanded(&self) -> usize {
        self.expanded
    }

    /// Plans from `from` to `goal`, driving only through tiles `passable` accepts (the goal tile
    /// itself may be any tile but an [`Tile::Obstacle`]). Returns the tile reached and the
    /// actions, or `None` when no such tile can be reached. A goal the robot already stands on
    /// is reached by an empty plan.
    pub fn plan(
        &mut self,
        map: &TileMap,
        from: Pose,
        goal: Goal,
        passable: impl Fn(Tile) -> bool,
    ) -> Option<(Pos, &[Action])> {
        match goal {
            Goal::Tile(target) => {
                if !map.contains(target) || map.get(target) == Some(Tile::Obstacle) {
                    self.prepare(map);
                    self.expanded = 0;
                    self.path.clear();
                    return None;
                }
                self.search(
                    map,
                    from,
                    Some(target),
                    |pos, _| pos == target,
                    |_| 0,
                    passable,
                )
            }
            Goal::Nearest(tile) => self.plan_best(map, from, |_, t| t == tile, |_| 0, passable),
        }
    }

    /// Plans to the goal tile with the lowest cost plus `penalty`, other than the one the robot
    /// stands on; ties go to the top-most, then left-most. The penalty lets the caller prefer
    /// some goals without a second search. `is_goal` alone decides what a goal is, even an
    /// [`Tile::Obstacle`]: a saved obstacle the cleaner means to try once.
    pub fn plan_best(
        &mut self,
        map: &TileMap,
        from: Pose,
        is_goal: impl Fn(Pos, Tile) -> bool,
        penalty: impl Fn(Pos) -> u32,
        passable: impl Fn(Tile) -> bool,
    ) -> Option<(Pos, &[Action])> {
        self.search(
            map,
            from,
            None,
            |pos, t| pos != from.pos && is_goal(pos, t),
            penalty,
            passable,
        )
    }

    /// The search behind both: A* towards `target` when there is one, taking the first goal;
    /// otherwise Dijkstra with goal penalties.
    fn search(
        &mut self,
        map: &TileMap,
        from: Pose,
        target: Option<Pos>,
        is_goal: impl Fn(Pos, Tile) -> bool,
        penalty: impl Fn(Pos) -> u32,
        passable: impl Fn(Tile) -> bool,
    ) -> Option<(Pos, &[Action])> {
        self.prepare(map);
        self.expanded = 0;
        self.path.clear();
        let w = usize::from(map.width());
        let state = |pos: Pos, h: Heading| {
            ((usize::from(pos.y) * w + usize::from(pos.x)) * 4 + h.index()) as u32
        };
        let heuristic = |pose: Pose| target.map_or(0, |t| lower_bound(pose, t));
        let first_only = target.is_some();
        let goal_at = |pos: Pos| map.get(pos).is_some_and(|tile| is_goal(pos, tile));
        if goal_at(from.pos) {
            return Some((from.pos, &self.path));
        }

        let start = state(from.pos, from.heading);
        let mut f = heuristic(from);
        self.open_state(start, 0, NONE, f);
        // The best goal so far: its score (cost plus penalty) and tile.
        let mut best: Option<(u32, Pos)> = None;
        while self.queued > 0 {
            let Some(key) = self.open[f as usize % BUCKETS].pop() else {
                f += 1;
                continue;
            };
            self.queued -= 1;
            let s = key as u32;
            let g = (key >> 32) as u32;
            if g > self.cost[s as usize] {
                continue; // stale: a cheaper way here was found after this entry
            }
            let pose = pose_of(map, s);
            if let Some((best_score, _)) = best {
                // Costs pop in order and penalties are never negative: nothing later can win.
                if g > best_score {
                    break;
                }
            }
            if goal_at(pose.pos) {
                let score = g + penalty(pose.pos);
                let better = match best {
                    None => true,
                    Some((b, p)) => (score, pose.pos.y, pose.pos.x) < (b, p.y, p.x),
                };
                if better {
                    best = Some((score, pose.pos));
                    self.path_end(s);
                }
                if first_only {
                    break;
                }
                continue;
            }
            if best.is_some_and(|(b, _)| g >= b) {
                continue; // its successors cost more than the best score
            }
            self.expanded += 1;
            let next_g = g + 1;
            for heading in [pose.heading.left(), pose.heading.right()] {
                let t = state(pose.pos, heading);
                self.open_state(t, next_g, s, heuristic(Pose { heading, ..pose }));
            }
            if let Some(ahead) = map.neighbor(pose.pos, pose.heading) {
                let tile = map.get(ahead).unwrap_or(Tile::Obstacle);
                if passable(tile) || goal_at(ahead) {
                    let t = state(ahead, pose.heading);
                    self.open_state(
                        t,
                        next_g,
                        s,
                        heuristic(Pose {
                            pos: ahead,
                            heading: pose.heading,
                        }),
                    );
                }
            }
        }
        self.clear_open();
        let (_, pos) = best?;
        Some((pos, &self.path))
    }

    /// Resizes the buffers for `map` if needed and starts a new search generation, so stale
    /// costs need no clearing.
    fn prepare(&mut self, map: &TileMap) {
        let states = map.len() * 4;
        if self.width != map.width() || self.height != map.height() || self.cost.len() != states {
            self.width = map.width();
            self.height = map.height();
            self.cost = vec![0; states];
            self.parent = vec![NONE; states];
            self.stamp = vec![0; states];
            self.generation = 0;
        }
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.stamp.fill(0);
            self.generation = 1;
        }
        self.clear_open();
    }

    fn clear_open(&mut self) {
        for bucket in &mut self.open {
            bucket.clear();
        }
        self.queued = 0;
    }

    /// Records a way to state `s` at cost `g` if it beats what is known, and queues it.
    fn open_state(&mut self, s: u32, g: u32, parent: u32, h: u32) {
        let i = s as usize;
        if self.stamp[i] == self.generation && self.cost[i] <= g {
            return;
        }
        self.stamp[i] = self.generation;
        self.cost[i] = g;
        self.parent[i] = parent;
        self.open[(g + h) as usize % BUCKETS].push((u64::from(g) << 32) | u64::from(s));
        self.queued += 1;
    }

    /// Rebuilds the actions that lead to state `end` into `self.path`.
    fn path_end(&mut self, end: u32) {
        self.path.clear();
        let mut s = end;
        while self.parent[s as usize] != NONE {
            let p = self.parent[s as usize];
            let action = if p / 4 != s / 4 {
                Action::Forward
            } else if Heading::from_index(p as usize % 4).left()
                == Heading::from_index(s as usize % 4)
            {
                Action::TurnLeft
            } else {
                Action::TurnRight
            };
            self.path.push(action);
            s = p;
        }
        self.path.reverse();
    }
}

fn pose_of(map: &TileMap, s: u32) -> Pose {
    let pos = map.pos(s as usize / 4);
    Pose {
        pos,
        heading: Heading::from_index(s as usize % 4),
    }
}

/// Forward moves plus the fewest turns to reach `target` from `pose`: never more than the real
/// cost, and it drops by at most one per action, so A* never reopens a state.
pub fn lower_bound(pose: Pose, target: Pos) -> u32 {
    let moves = pose.pos.manhattan(target);
    let horizontal = match target.x.cmp(&pose.pos.x) {
        std::cmp::Ordering::Greater => Some(Heading::East),
        std::cmp::Ordering::Less => Some(Heading::West),
        std::cmp::Ordering::Equal => None,
    };
    let vertical = match target.y.cmp(&pose.pos.y) {
        std::cmp::Ordering::Greater => Some(Heading::South),
        std::cmp::Ordering::Less => Some(Heading::North),
        std::cmp::Ordering::Equal => None,
    };
    let turns = match (horizontal, vertical) {
        (None, None) => 0,
        (Some(d), None) | (None, Some(d)) => pose.heading.turns_to(d),
        (Some(a), Some(b)) => {
            if pose.heading == a || pose.heading == b {
                1
            } else {
                2
            }
        }
    };
    moves + turns
}

#[cfg(test)]
mod tests {
    use super::*;

    fn free(t: Tile) -> bool {
        matches!(t, Tile::Uncleaned | Tile::Cleaned)
    }

    #[test]
    fn straight_ahead_costs_the_distance() {
        let map = TileMap::new(5, 5).unwrap();
        let mut planner = Planner::new();
        let (pos, path) = planner
            .plan(
                &map,
                Pose::new(0, 4, Heading::North),
                Goal::Tile(Pos::new(0, 0)),
                free,
            )
            .unwrap();
        assert_eq!(pos, Pos::new(0, 0));
        assert_eq!(path, &[Action::Forward; 4]);
    }

    #[test]
    fn turns_are_counted() {
        let map = TileMap::new(5, 5).unwrap();
        let mut planner = Planner::new();
        let (_, path) = planner
            .plan(
                &map,
                Pose::new(0, 0, Heading::North),
                Goal::Tile(Pos::new(4, 4)),
                free,
            )
            .unwrap();
        // One turn to face east, four forward, one turn south, four forward.
        assert_eq!(path.len(), 10);
        assert_eq!(path.iter().filter(|a| **a == Action::Forward).count(), 8);
    }

    #[test]
    fn goes_around_obstacles_and_reports_unreachable() {
        let mut map = TileMap::new(3, 3).unwrap();
        map.set(Pos::new(1, 0), Tile::Obstacle);
        map.set(Pos::new(1, 1), Tile::Obstacle);
        let mut planner = Planner::new();
        let (_, path) = planner
            .plan(
                &map,
                Pose::new(0, 0, Heading::East),
                Goal::Tile(Pos::new(2, 0)),
                free,
            )
            .unwrap();
        // Down two, across two, up two, with the turns: R F F L F F L F F.
        assert_eq!(path.len(), 9);
        map.set(Pos::new(1, 2), Tile::Detected);
        assert!(planner
            .plan(
                &map,
                Pose::new(0, 0, Heading::East),
                Goal::Tile(Pos::new(2, 0)),
                free
            )
            .is_none());
    }

    #[test]
    fn nearest_prefers_the_top_row_on_ties() {
        let mut map = TileMap::new(3, 3).unwrap();
        for (pos, _) in map.clone().iter() {
            map.set(pos, Tile::Cleaned);
        }
        map.set(Pos::new(1, 0), Tile::Uncleaned);
        map.set(Pos::new(1, 2), Tile::Uncleaned);
        let mut planner = Planner::new();
        // From the centre facing east, both are one turn and one forward away.
        let (pos, path) = planner
            .plan(
                &map,
                Pose::new(1, 1, Heading::East),
                Goal::Nearest(Tile::Uncleaned),
                free,
            )
            .unwrap();
        assert_eq!(pos, Pos::new(1, 0));
        assert_eq!(path, &[Action::TurnLeft, Action::Forward]);
    }

    #[test]
    fn penalties_choose_among_goals() {
        let mut map = TileMap::new(5, 1).unwrap();
        for x in 0..5 {
            map.set(Pos::new(x, 0), Tile::Cleaned);
        }
        map.set(Pos::new(0, 0), Tile::Uncleaned);
        map.set(Pos::new(3, 0), Tile::Uncleaned);
        let mut planner = Planner::new();
        let from = Pose::new(2, 0, Heading::East);
        let goal = |_, t| t == Tile::Uncleaned;
        // One forward to (3,0); two turns and two forward to (0,0).
        let near = planner.plan_best(&map, from, goal, |_| 0, free);
        assert_eq!(
            near.map(|(p, path)| (p, path.len())),
            Some((Pos::new(3, 0), 1))
        );
        let penalty = |p: Pos| if p.x == 3 { 4 } else { 0 };
        let far = planner.plan_best(&map, from, goal, penalty, free);
        assert_eq!(
            far.map(|(p, path)| (p, path.len())),
            Some((Pos::new(0, 0), 4))
        );
    }

    /// Exact costs to reach `target` from every pose, by a plain breadth-first search
    /// backwards from the target, independent of the planner.
    fn exact_costs(map: &TileMap, target: Pos) -> std::collections::HashMap<Pose, u32> {
        let mut cost = std::collections::HashMap::new();
        let mut queue = std::collections::VecDeque::new();
        for heading in Heading::ALL {
            let pose = Pose {
                pos: target,
                heading,
            };
            cost.insert(pose, 0);
            queue.push_back(pose);
        }
        while let Some(pose) = queue.pop_front() {
            let c = cost[&pose];
            // Predecessors: the same tile turned either way, or the tile behind.
            let mut before = vec![
                Pose {
                    heading: pose.heading.left(),
                    ..pose
                },
                Pose {
                    heading: pose.heading.right(),
                    ..pose
                },
            ];
            if let Some(back) = map.neighbor(pose.pos, pose.heading.opposite()) {
                if free(map.get(back).unwrap()) {
                    before.push(Pose {
                        pos: back,
                        heading: pose.heading,
                    });
                }
            }
            for b in before {
                if let std::collections::hash_map::Entry::Vacant(e) = cost.entry(b) {
                    e.insert(c + 1);
                    queue.push_back(b);
                }
            }
        }
        cost
    }

    #[test]
    fn plans_are_optimal_and_the_heuristic_never_overestimates() {
        let mut map = TileMap::new(7, 6).unwrap();
        for (x, y) in [(2, 0), (2, 1), (2, 2), (4, 3), (5, 3), (1, 4)] {
            map.set(Pos::new(x, y), Tile::Obstacle);
        }
        let mut planner = Planner::new();
        for target in [Pos::new(3, 2), Pos::new(6, 5), Pos::new(0, 0)] {
            let exact = exact_costs(&map, target);
            for (pos, tile) in map.iter() {
                if !free(tile) {
                    continue;
                }
                for heading in Heading::ALL {
                    let pose = Pose { pos, heading };
                    let (_, path) = planner.plan(&map, pose, Goal::Tile(target), free).unwrap();
                    assert_eq!(path.len() as u32, exact[&pose], "{pose:?} to {target:?}");
                    assert!(lower_bound(pose, target) <= exact[&pose], "{pose:?}");
                    // The plan really leads there.
                    let mut at = pose;
                    for &a in path {
                        at = at.after(a, map.width(), map.height()).unwrap();
                        assert!(free(map.get(at.pos).unwrap()));
                    }
                    assert_eq!(at.pos, target);
                }
            }
        }
    }
}
