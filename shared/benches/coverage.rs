//! Coverage report: this cleaner against a nearest-first cleaner and against the floor, on the
//! same generated rooms in the same run. Run with `cargo bench -p shared --bench coverage`.
//!
//! - **This cleaner**: [`shared::Cleaner`], stepped by [`sim::run`], on a first run (nothing
//!   known) and on a second run from the map its first run saved.
//! - **Nearest-first**: written here, under the same rules. It drives by breadth-first search
//!   over (tile, heading), unit cost per forward move and per turn, to the nearest `0` tile,
//!   arriving by a forward move into it; a blocked move marks `t` (a `p` or a third block
//!   `x`), backs up and plans again; when no `0` tile can be reached every `t` becomes `p` and
//!   they are tried nearest first; then it drives to the end-point. It has no second run of its
//!   own: it would ignore the map.
//! - **Floor**: (reachable tiles − 1) forward moves, plus three actions (the blocked forward, the
//!   back-up, one turn) per bump no cleaner that obeys R-AvoidMobile can avoid: two per obstacle
//!   tile next to a reachable tile on a first run (found, then rechecked), one on a second run
//!   (the saved obstacle tried once), and one per mobile obstacle met.
//!
//! Classes: empty rooms (which must be exactly a back-and-forth sweep), furnished rooms (10–20%
//! furniture and a few mobile obstacles), offices (rooms off a corridor, through doors), mazes
//! of corridors, bars across the room, rooms with walled-in pockets, and the three 8×8 rooms
//! of the 2018 design. Per class it prints the mean actions per reachable tile of each, the
//! ratios of the means, and the worst single room. Every run must clean every reachable tile
//! and end as the ground truth says; a second run must never cost more than its first.
//!
//! `-- --seed N` generates other rooms of the same classes; `SHOW=<class>` in the environment
//! prints each room of that class where this cleaner's first run costs more than
//! nearest-first's, with both counts.
//!
//! Last, the decision times of this cleaner on 100×100 rooms: the worst single decision and the
//! median, first and second runs.

use shared::sim::{self, Cell, Room};
use shared::{Action, Heading, Outcome, Output, Pos, Pose, Tile, TileMap};
use std::collections::VecDeque;
use std::time::Instant;

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

// ---------------------------------------------------------------------------------------------
// Rooms

/// Whether (x, y) is within one tile of the start or the end, where nothing is put.
fn near_corner(w: usize, h: usize, x: usize, y: usize) -> bool {
    (x <= 1 && y <= 1) || (x + 2 >= w && y + 2 >= h)
}

/// Pieces of furniture over `share` of the free floor: small (1×1 to 4×3) or large (2×2 to
/// 6×4) ones, never within a tile of the start or the end.
fn furnish(cells: &mut [Cell], w: usize, h: usize, share: f64, large: bool, rng: &mut Rng) {
    let target = (share * (w * h) as f64).round() as usize;
    let mut covered = 0;
    let mut tries = 0;
    while covered < target && tries < 10_000 {
        tries += 1;
        let (fw, fh) = if large {
            (2 + rng.below(5), 2 + rng.below(3))
        } else {
            (1 + rng.below(4), 1 + rng.below(3))
        };
        let (fw, fh) = if rng.below(2) == 0 {
            (fw, fh)
        } else {
            (fh, fw)
        };
        if fw > w || fh > h {
            continue;
        }
        let (x0, y0) = (rng.below(w - fw + 1), rng.below(h - fh + 1));
        if (y0..y0 + fh).any(|y| (x0..x0 + fw).any(|x| near_corner(w, h, x, y))) {
            continue;
        }
        for y in y0..y0 + fh {
            for x in x0..x0 + fw {
                if cells[y * w + x] == Cell::Free && covered < target {
                    cells[y * w + x] = Cell::Fixed;
                    covered += 1;
                }
            }
        }
    }
}

/// `n` mobile obstacles on free tiles away from the corners.
fn mobiles(cells: &mut [Cell], w: usize, h: usize, n: usize, rng: &mut Rng) {
    let mut placed = 0;
    for _ in 0..1000 {
        if placed == n {
            break;
        }
        let (x, y) = (rng.below(w), rng.below(h));
        if cells[y * w + x] == Cell::Free && !near_corner(w, h, x, y) {
            cells[y * w + x] = Cell::Mobile { present: true };
            placed += 1;
        }
    }
}

fn room(w: usize, h: usize, cells: Vec<Cell>) -> Room {
    Room::from_cells(w, h, cells).expect("sizes are in range")
}

fn furnished(side: usize, share: f64, large: bool, rng: &mut Rng) -> Room {
    let mut cells = vec![Cell::Free; side * side];
    furnish(&mut cells, side, side, share, large, rng);
    let n = 1 + rng.below(1 + side / 10);
    mobiles(&mut cells, side, side, n, rng);
    room(side, side, cells)
}

/// Offices: a band of rooms along the top wall, a corridor two tiles wide, a band along the
/// bottom; one door from each office to the corridor; a desk in some, a chair that moves.
fn offices(w: usize, h: usize, rng: &mut Rng) -> Room {
    let mut cells = vec![Cell::Free; w * h];
    let top = (h - 4) / 2; // rows 0..top are offices, `top` a wall
    let bottom = top + 3; // rows top+1, top+2 the corridor, `bottom` a wall
    for x in 0..w {
        cells[top * w + x] = Cell::Fixed;
        cells[bottom * w + x] = Cell::Fixed;
    }
    for (y0, y1, wall) in [(0, top, top), (bottom + 1, h, bottom)] {
        let mut x0 = 0;
        while x0 < w {
            let width = (4 + rng.below(4)).min(w - x0);
            let x1 = x0 + width; // the office is x0..x1, a wall at x1
            if x1 < w {
                for y in y0..y1 {
                    cells[y * w + x1] = Cell::Fixed;
                }
            }
            let door = x0 + rng.below(width);
            cells[wall * w + door] = Cell::Free;
            if rng.below(2) == 0 && width >= 3 && y1 - y0 >= 3 {
                let (dx, dy) = (
                    x0 + 1 + rng.below(width - 2),
                    y0 + 1 + rng.below(y1 - y0 - 2),
                );
                if !near_corner(w, h, dx, dy) {
                    cells[dy * w + dx] = Cell::Fixed;
                }
            }
            x0 = x1 + 1;
        }
    }
    mobiles(&mut cells, w, h, 1 + rng.below(2), rng);
    room(w, h, cells)
}

/// A maze of corridors one tile wide: cells on the even rows and columns, carved by a
/// depth-first walk, so every corridor is reachable and there is one way between two cells.
fn maze(side: usize, rng: &mut Rng) -> Room {
    let mut cells = vec![Cell::Fixed; side * side];
    let n = side.div_ceil(2);
    let mut seen = vec![false; n * n];
    let mut stack = vec![(0usize, 0usize)];
    seen[0] = true;
    cells[0] = Cell::Free;
    while let Some(&(cx, cy)) = stack.last() {
        let mut next = Vec::new();
        if cx > 0 && !seen[cy * n + cx - 1] {
            next.push((cx - 1, cy));
        }
        if cx + 1 < n && !seen[cy * n + cx + 1] {
            next.push((cx + 1, cy));
        }
        if cy > 0 && !seen[(cy - 1) * n + cx] {
            next.push((cx, cy - 1));
        }
        if cy + 1 < n && !seen[(cy + 1) * n + cx] {
            next.push((cx, cy + 1));
        }
        if next.is_empty() {
            stack.pop();
            continue;
        }
        let (nx, ny) = next[rng.below(next.len())];
        seen[ny * n + nx] = true;
        cells[(cy + ny) * side + (cx + nx)] = Cell::Free; // the wall between
        cells[2 * ny * side + 2 * nx] = Cell::Free;
        stack.push((nx, ny));
    }
    room(side, side, cells)
}

/// A bar the length of the room, across or down it, with some furniture: the end-point
/// cannot be reached.
fn bar(side: usize, rng: &mut Rng) -> Room {
    let mut cells = vec![Cell::Free; side * side];
    furnish(&mut cells, side, side, 0.08, false, rng);
    let at = 2 + rng.below(side - 4);
    let across = rng.below(2) == 0;
    for i in 0..side {
        let k = if across { at * side + i } else { i * side + at };
        cells[k] = Cell::Fixed;
    }
    mobiles(&mut cells, side, side, 1, rng);
    room(side, side, cells)
}

/// A room with walled-in pockets (rings of obstacles around free tiles no one can reach) and
/// some furniture.
fn pockets(side: usize, rng: &mut Rng) -> Room {
    let mut cells = vec![Cell::Free; side * side];
    furnish(&mut cells, side, side, 0.06, false, rng);
    for _ in 0..1 + side / 8 {
        let inner = 1 + rng.below(3);
        let outer = inner + 2;
        let (x0, y0) = (rng.below(side - outer), rng.below(side - outer));
        if (y0..y0 + outer).any(|y| (x0..x0 + outer).any(|x| near_corner(side, side, x, y))) {
            continue;
        }
        for y in y0..y0 + outer {
            for x in x0..x0 + outer {
                let edge = x == x0 || y == y0 || x == x0 + outer - 1 || y == y0 + outer - 1;
                cells[y * side + x] = if edge { Cell::Fixed } else { Cell::Free };
            }
        }
    }
    mobiles(&mut cells, side, side, 1, rng);
    room(side, side, cells)
}

fn parse(text: &str) -> Room {
    Room::parse(text).expect("a valid room")
}

/// The 8×8 rooms of the 2018 design: its table and cat, a 2×2 block among furniture (the
/// shipped `furnished.txt`), and a wardrobe that cuts a corner off.
fn trio() -> Vec<(&'static str, Room)> {
    vec![
        (
            "table and cat",
            parse(
                "........\n........\n........\n..##....\n........\n....m...\n........\n........\n",
            ),
        ),
        (
            "2×2 block",
            parse(
                "........\n..##....\n..##..#.\n......#.\n.m......\n........\n....#...\n........\n",
            ),
        ),
        (
            "cut-off corner",
            parse(
                ".....#..\n.....#..\n.....###\n........\n........\n........\n........\n........\n",
            ),
        ),
    ]
}

struct Class {
    name: &'static str,
    rooms: Vec<Room>,
}

fn classes(quick: bool, seed: u64) -> Vec<Class> {
    let mut rng = Rng(seed);
    let empty_sizes: &[(usize, usize)] = if quick {
        &[(8, 8), (5, 3)]
    } else {
        &[
            (8, 8),
            (1, 1),
            (1, 9),
            (9, 1),
            (2, 2),
            (3, 7),
            (7, 3),
            (5, 5),
            (10, 10),
            (16, 9),
            (9, 16),
            (20, 20),
            (33, 17),
            (40, 40),
        ]
    };
    let empty = empty_sizes
        .iter()
        .map(|&(w, h)| room(w, h, vec![Cell::Free; w * h]))
        .collect();
    let (sides, each): (&[usize], usize) = if quick {
        (&[12], 1)
    } else {
        (&[10, 20, 30, 40], 2)
    };
    let mut furnished_rooms = Vec::new();
    for &side in sides {
        for share in [0.10, 0.15, 0.20] {
            for large in [false, true] {
                for _ in 0..each {
                    furnished_rooms.push(furnished(side, share, large, &mut rng));
                }
            }
        }
    }
    let office_sizes: &[(usize, usize)] = if quick {
        &[(16, 12)]
    } else {
        &[(20, 12), (30, 14), (30, 20), (40, 16), (40, 24), (24, 24)]
    };
    let office_rooms = office_sizes
        .iter()
        .map(|&(w, h)| offices(w, h, &mut rng))
        .collect();
    let maze_sides: &[usize] = if quick {
        &[11]
    } else {
        &[21, 21, 21, 21, 11, 11, 31, 31]
    };
    let mazes = maze_sides.iter().map(|&s| maze(s, &mut rng)).collect();
    let n = if quick { 1 } else { 8 };
    let bars = (0..n).map(|i| bar(8 + 4 * i, &mut rng)).collect();
    let mut pocket_rooms = vec![parse(
        "........\n...#....\n..#.#...\n...#....\n........\n......m.\n........\n........\n",
    )];
    pocket_rooms.extend((0..n).map(|i| pockets(10 + 4 * i, &mut rng)));
    vec![
        Class {
            name: "empty",
            rooms: empty,
        },
        Class {
            name: "furnished",
            rooms: furnished_rooms,
        },
        Class {
            name: "offices",
            rooms: office_rooms,
        },
        Class {
            name: "mazes",
            rooms: mazes,
        },
        Class {
            name: "bars",
            rooms: bars,
        },
        Class {
            name: "pockets",
            rooms: pocket_rooms,
        },
        Class {
            name: "2018",
            rooms: trio().into_iter().map(|(_, r)| r).collect(),
        },
    ]
}

// ---------------------------------------------------------------------------------------------
// The floor

/// The floor of a first and of a second run of `room`, in actions.
fn floors(room: &Room) -> (usize, usize) {
    let (w, h) = (room.width(), room.height());
    let reachable = room.reachable();
    let index = |p: Pos| usize::from(p.y) * usize::from(w) + usize::from(p.x);
    let mut fixed_next_to_floor = 0;
    let mut mobile = 0;
    for y in 0..h {
        for x in 0..w {
            let pos = Pos::new(x, y);
            match room.cell(pos) {
                Cell::Fixed => {
                    let touches = Heading::ALL
                        .iter()
                        .any(|&d| pos.step(d, w, h).is_some_and(|n| reachable[index(n)]));
                    fixed_next_to_floor += usize::from(touches);
                }
                Cell::Mobile { .. } if reachable[index(pos)] => mobile += 1,
                _ => {}
            }
        }
    }
    let moves = reachable.iter().filter(|&&r| r).count() - 1;
    (
        moves + 3 * (2 * fixed_next_to_floor + mobile),
        moves + 3 * (fixed_next_to_floor + mobile),
    )
}

// ---------------------------------------------------------------------------------------------
// Nearest-first

/// What nearest-first did: its actions, tiles cleaned, and how it ended.
struct Baseline {
    actions: usize,
    /// Actions before the first recheck round.
    sweep: usize,
    cleaned: usize,
    outcome: Outcome,
}

/// Breadth-first search over (tile, heading) from `from` to the nearest tile `goal` accepts,
/// entered by a forward move, through tiles `open` accepts. Returns the actions.
fn bfs(
    map: &TileMap,
    from: Pose,
    goal: impl Fn(Pos, Tile) -> bool,
    open: impl Fn(Tile) -> bool,
) -> Option<Vec<Action>> {
    let (w, h) = (map.width(), map.height());
    let state = |p: Pose| map.index(p.pos) * 4 + p.heading.index();
    let mut parent: Vec<Option<(usize, Action)>> = vec![None; map.len() * 4];
    let mut seen = vec![false; map.len() * 4];
    let mut queue = VecDeque::from([from]);
    seen[state(from)] = true;
    while let Some(pose) = queue.pop_front() {
        let s = state(pose);
        for action in [Action::Forward, Action::TurnLeft, Action::TurnRight] {
            let Some(next) = pose.after(action, w, h) else {
                continue;
            };
            let t = state(next);
            if seen[t] {
                continue;
            }
            let tile = map.get(next.pos).unwrap_or(Tile::Obstacle);
            let arrives = action == Action::Forward && goal(next.pos, tile);
            if action == Action::Forward && !arrives && !open(tile) {
                continue;
            }
            seen[t] = true;
            parent[t] = Some((s, action));
            if arrives {
                let mut path = Vec::new();
                let mut at = t;
                while let Some((p, a)) = parent[at] {
                    path.push(a);
                    at = p;
                }
                path.reverse();
                return Some(path);
            }
            queue.push_back(next);
        }
    }
    None
}

fn nearest_first(room: &Room) -> Baseline {
    let (w, h) = (room.width(), room.height());
    let mut map = TileMap::new(usize::from(w), usize::from(h)).expect("sizes are in range");
    let mut truth: Vec<Cell> = map.iter().map(|(p, _)| room.cell(p)).collect();
    let mut blocks = vec![0u8; map.len()];
    let mut pose = Pose::new(0, 0, Heading::North);
    map.set(pose.pos, Tile::Cleaned);
    let free = |t: Tile| matches!(t, Tile::Uncleaned | Tile::Cleaned);
    let mut actions = 0;
    let mut sweep = None;
    let limit = shared::sweep::action_limit(w, h);
    let outcome = 'run: loop {
        let end = map.end();
        let plan = bfs(&map, pose, |_, t| t == Tile::Uncleaned, free)
            .or_else(|| {
                if map.count(Tile::Detected) > 0 {
                    sweep.get_or_insert(actions);
                    for (p, t) in map.clone().iter() {
                        if t == Tile::Detected {
                            map.set(p, Tile::Rechecking);
                        }
                    }
                }
                bfs(&map, pose, |_, t| t == Tile::Rechecking, free)
            })
            .or_else(|| (pose.pos != end).then(|| bfs(&map, pose, |p, _| p == end, free))?);
        let Some(plan) = plan else {
            break if pose.pos == end {
                Outcome::Completed
            } else {
                Outcome::EndUnreachable
            };
        };
        for action in plan {
            actions += 1;
            assert!(actions < limit, "nearest-first runs on\n{}", room.render());
            let Some(next) = pose.after(action, w, h) else {
                unreachable!("the search stays on the grid");
            };
            if action != Action::Forward {
                pose = next;
                continue;
            }
            let i = map.index(next.pos);
            let blocked = match truth[i] {
                Cell::Free | Cell::Mobile { present: false } => false,
                Cell::Fixed => true,
                Cell::Mobile { present: true } => {
                    truth[i] = Cell::Mobile { present: false };
                    true
                }
            };
            if blocked {
                blocks[i] += 1;
                let was = map.get(next.pos);
                let tile = if was == Some(Tile::Rechecking) || blocks[i] >= 3 {
                    Tile::Obstacle
                } else {
                    Tile::Detected
                };
                map.set(next.pos, tile);
                actions += 1; // the back-up
                continue 'run;
            }
            pose = next;
            map.set(pose.pos, Tile::Cleaned);
        }
    };
    Baseline {
        actions,
        sweep: sweep.unwrap_or(actions),
        cleaned: map.count(Tile::Cleaned),
        outcome,
    }
}

// ---------------------------------------------------------------------------------------------
// This cleaner

/// A run of this cleaner, with the actions it took before its first recheck round.
fn cleaner(room: &Room, saved: Option<TileMap>) -> (sim::Report, usize) {
    let mut actions = 0;
    let mut sweep = None;
    let report = sim::run(
        room,
        saved,
        shared::sweep::action_limit(room.width(), room.height()),
        |c, i| {
            let out = c.handle(i)?;
            for o in &out {
                match o {
                    Output::Act(_) => actions += 1,
                    Output::Tile {
                        tile: Tile::Rechecking,
                        ..
                    } => {
                        sweep.get_or_insert(actions);
                    }
                    _ => {}
                }
            }
            Ok(out)
        },
    )
    .expect("the run finishes");
    check(
        room,
        report.cleaned_tiles,
        report.reachable_tiles,
        report.outcome,
        report.end_reachable,
    );
    let sweep = sweep.unwrap_or(report.actions.len());
    (report, sweep)
}

/// Every reachable tile cleaned, and the run ends as the ground truth says.
fn check(room: &Room, cleaned: usize, reachable: usize, outcome: Outcome, end_reachable: bool) {
    assert_eq!(cleaned, reachable, "\n{}", room.render());
    let expected = if end_reachable {
        Outcome::Completed
    } else {
        Outcome::EndUnreachable
    };
    assert_eq!(outcome, expected, "\n{}", room.render());
}

// ---------------------------------------------------------------------------------------------
// The report

#[derive(Default)]
struct Tally {
    rooms: usize,
    reachable: usize,
    first: usize,
    first_sweep: usize,
    nearest_sweep: usize,
    nearest: usize,
    floor1: usize,
    /// Rooms with a saved map (a completed first run), and their sums.
    rooms2: usize,
    reachable2: usize,
    first2: usize,
    second: usize,
    floor2: usize,
    /// Worst single room: this cleaner's first run over nearest-first's.
    worst_vs_nearest: f64,
    worst_first_vs_floor: f64,
    worst_second_vs_floor: f64,
    /// Second runs that cost more than the first run of the same room.
    second_costlier: usize,
    /// Where the actions went, first and second runs: revisits, turns, bumps (with back-ups).
    split1: [usize; 3],
    split2: [usize; 3],
}

/// A run's actions beyond its cleaning moves: forward moves onto tiles already cleaned, turns,
/// and bumps with their back-ups.
fn split(report: &sim::Report) -> [usize; 3] {
    let moved = report.forward - report.bumps;
    [
        moved - (report.cleaned_tiles - 1),
        report.turns,
        report.bumps + report.backups,
    ]
}

fn main() {
    // `cargo test --benches` runs benches once with --bench absent; keep that quick.
    let quick = !std::env::args().any(|a| a == "--bench");
    // `-- --seed N` generates other rooms of the same classes, to check a change on rooms it
    // was not tuned on.
    let args: Vec<String> = std::env::args().collect();
    let seed = args
        .iter()
        .position(|a| a == "--seed")
        .and_then(|i| args.get(i + 1)?.parse::<u64>().ok())
        .map_or(0x2018_5eed, |n| n.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    println!("Actions per reachable tile; ratios of the class means; worst = worst single room");
    println!(
        "{:>9} {:>5} | {:>6} {:>7} {:>6} {:>7} {:>7} {:>7} | {:>6} {:>6} {:>7} {:>7} {:>6}",
        "class",
        "rooms",
        "this",
        "nearest",
        "floor",
        "vs near",
        "worst",
        "vs floor",
        "2nd",
        "floor",
        "vs floor",
        "worst",
        "2nd>1st"
    );
    println!("rooms from seed {seed:#x}");
    for class in classes(quick, seed) {
        let mut t = Tally::default();
        let mut empty_exact = true;
        for room in &class.rooms {
            let (first, sweep) = cleaner(room, None);
            let base = nearest_first(room);
            check(
                room,
                base.cleaned,
                first.reachable_tiles,
                base.outcome,
                first.end_reachable,
            );
            let (floor1, floor2) = floors(room);
            let second = first
                .saved
                .as_ref()
                .map(|saved| cleaner(room, Some(saved.clone())).0);
            let (a1, an) = (first.actions.len(), base.actions);
            if class.name == "empty" {
                empty_exact &= a1 == shared::sweep::sweep_actions(room.width(), room.height());
            }
            let ratio = |a: usize, b: usize| if b == 0 { 1.0 } else { a as f64 / b as f64 };
            t.rooms += 1;
            t.reachable += first.reachable_tiles;
            t.first += a1;
            t.first_sweep += sweep;
            t.nearest_sweep += base.sweep;
            t.nearest += an;
            t.floor1 += floor1;
            for (s, n) in t.split1.iter_mut().zip(split(&first)) {
                *s += n;
            }
            t.worst_vs_nearest = t.worst_vs_nearest.max(ratio(a1, an));
            if std::env::var("SHOW").is_ok_and(|c| c == class.name) && ratio(a1, an) > 1.0 {
                println!(
                    "{} vs {} (sweeps {} vs {})\n{}",
                    a1,
                    an,
                    sweep,
                    base.sweep,
                    room.render()
                );
            }
            t.worst_first_vs_floor = t.worst_first_vs_floor.max(ratio(a1, floor1));
            if let Some(second) = second {
                let a2 = second.actions.len();
                t.rooms2 += 1;
                t.reachable2 += first.reachable_tiles;
                t.first2 += a1;
                t.second += a2;
                t.floor2 += floor2;
                t.worst_second_vs_floor = t.worst_second_vs_floor.max(ratio(a2, floor2));
                t.second_costlier += usize::from(a2 > a1);
                for (s, n) in t.split2.iter_mut().zip(split(&second)) {
                    *s += n;
                }
            }
        }
        let per = |n: usize| n as f64 / t.reachable as f64;
        let per2 = |n: usize| n as f64 / t.reachable2 as f64;
        let second = if t.rooms2 == 0 {
            format!("{:>6} {:>6} {:>7} {:>7} {:>6}", "—", "—", "—", "—", "—")
        } else {
            format!(
                "{:>6.3} {:>6.3} {:>7.3} {:>7.3} {:>6}",
                per2(t.second),
                per2(t.floor2),
                t.second as f64 / t.floor2 as f64,
                t.worst_second_vs_floor,
                t.second_costlier,
            )
        };
        println!(
            "{:>9} {:>5} | {:>6.3} {:>7.3} {:>6.3} {:>7.3} {:>7.3} {:>7.3} | {second}",
            class.name,
            t.rooms,
            per(t.first),
            per(t.nearest),
            per(t.floor1),
            t.first as f64 / t.nearest as f64,
            t.worst_vs_nearest,
            t.first as f64 / t.floor1 as f64,
        );
        println!(
            "{:>9}   before the first recheck round: this {:.3}, nearest-first {:.3}",
            "",
            per(t.first_sweep),
            per(t.nearest_sweep)
        );
        println!(
            "{:>9}   revisits, turns, bumps: first {:.3} {:.3} {:.3}, second {:.3} {:.3} {:.3}",
            "",
            per(t.split1[0]),
            per(t.split1[1]),
            per(t.split1[2]),
            per2(t.split2[0]),
            per2(t.split2[1]),
            per2(t.split2[2]),
        );
        if class.name == "empty" {
            println!(
                "{:>9}   every empty room exactly a sweep: {}",
                "",
                if empty_exact { "yes" } else { "NO" }
            );
        }
        if class.name == "2018" {
            for (name, room) in &trio() {
                let (first, _) = cleaner(room, None);
                let (second, _) = cleaner(room, first.saved.clone());
                let (f1, f2) = floors(room);
                println!(
                    "{:>9}   {name}: first {} (nearest-first {}, floor {}), second {} (floor {})",
                    "",
                    first.actions.len(),
                    nearest_first(room).actions,
                    f1,
                    second.actions.len(),
                    f2,
                );
            }
        }
    }
    if !quick {
        decision_times();
    }
}

/// The slowest single decision and the median one, over first and second runs of furnished
/// rooms (100×100, and 40×40 where choices are weighed by trials), a maze and offices (whose
/// recheck rounds weigh the most `p` tiles). Each decision is timed as the best of three on
/// copies of the cleaner, to strip out the machine's own pauses.
fn decision_times() {
    println!("\nDecision time (every input of one run, each the best of 3)");
    println!(
        "{:>8} {:>7} {:>7} {:>10} {:>10} {:>10}",
        "room", "run", "kind", "decisions", "median", "max"
    );
    let mut rng = Rng(0x100_100);
    let mut rooms: Vec<(String, &str, Room)> = [(40, 0.10), (40, 0.20), (100, 0.10), (100, 0.20)]
        .into_iter()
        .map(|(side, share)| {
            let room = furnished(side, share, rng.below(2) == 0, &mut rng);
            (format!("{side}x{side}"), share_label(share), room)
        })
        .collect();
    // Walls beside every corridor: the most `p` tiles a recheck round weighs by trials.
    rooms.push(("39x39".into(), "maze", maze(39, &mut rng)));
    rooms.push(("40x40".into(), "offices", offices(40, 40, &mut rng)));
    for (size, kind, room) in rooms {
        let mut saved = None;
        for run in ["first", "second"] {
            let mut times = Vec::new();
            let limit = shared::sweep::action_limit(room.width(), room.height());
            let report = sim::run(&room, saved.clone(), limit, |c, i| {
                let mut best = f64::MAX;
                for _ in 0..3 {
                    let mut probe = c.clone();
                    let t = Instant::now();
                    let _ = probe.handle(i.clone());
                    best = best.min(t.elapsed().as_secs_f64() * 1e6);
                }
                times.push(best);
                c.handle(i)
            })
            .expect("the run finishes");
            times.sort_by(f64::total_cmp);
            println!(
                "{:>8} {:>7} {:>7} {:>10} {:>8.1}µs {:>8.0}µs",
                size,
                run,
                kind,
                times.len(),
                times[times.len() / 2],
                times[times.len() - 1],
            );
            saved = report.saved;
        }
    }
}

/// A furnished room's share of furniture, as the decision-time table prints it.
fn share_label(share: f64) -> &'static str {
    if share < 0.15 {
        "10%"
    } else {
        "20%"
    }
}
