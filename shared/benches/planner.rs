//! Replanning latency on 50×50, 100×100 and 200×200 rooms with 10% random obstacles.
//!
//! A cleaner replans after every bump and whenever its lane runs out. The situations measured
//! here are the real ones: each room is cleaned once in simulation, and every time the cleaner
//! had to plan a path (no `0` tile next to it) the map and pose are kept. The benchmark then
//! plans from each of them with the same planner the cleaner uses.
//!
//! - `replan/N`: cycles through all recorded situations (criterion's figure is their mean).
//! - `to_end/N`: from the start to the end-point across the whole room with every obstacle
//!   known, the longest plan a run makes.
//! - After criterion, a table of the distribution over situations (median, p90, p99, max),
//!   each situation timed as the best of several tries to strip out scheduling noise.

use criterion::{criterion_group, BenchmarkId, Criterion};
use shared::planner::{Goal, Planner};
use shared::sim::{self, Cell, Room};
use shared::{Heading, Input, Pose, Tile, TileMap};
use std::hint::black_box;
use std::time::Instant;

fn room(side: usize, seed: u64) -> Room {
    let mut state = seed;
    let cells = (0..side * side)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            if state.is_multiple_of(10) {
                Cell::Fixed
            } else {
                Cell::Free
            }
        })
        .collect();
    Room::from_cells(side, side, cells).expect("sizes are in range")
}

fn passable(t: Tile) -> bool {
    matches!(t, Tile::Uncleaned | Tile::Cleaned)
}

/// Every situation in a full run where the cleaner planned a path: no `0` neighbour, but `0`
/// tiles left to reach.
fn situations(room: &Room) -> Vec<(TileMap, Pose)> {
    let mut found = Vec::new();
    sim::run(
        room,
        None,
        shared::sweep::action_limit(room.width(), room.height()),
        |c, input| {
            if input == Input::Done && c.planned().next().is_none() {
                // The pending action's result decides; look at the state just after it.
                let mut probe = c.clone();
                probe.handle(Input::Done)?;
                let map = probe.map();
                let pose = probe.pose();
                let lane_step = Heading::ALL.iter().any(|&h| {
                    map.neighbor(pose.pos, h)
                        .is_some_and(|n| map.get(n) == Some(Tile::Uncleaned))
                });
                if !lane_step && map.count(Tile::Uncleaned) > 0 {
                    found.push((map.clone(), pose));
                }
            }
            c.handle(input)
        },
    )
    .expect("the run finishes");
    found.retain(|(map, pose)| {
        Planner::new()
            .plan(map, *pose, Goal::Nearest(Tile::Uncleaned), passable)
            .is_some()
    });
    found
}

const SIDES: [usize; 3] = [50, 100, 200];

fn benches(c: &mut Criterion) {
    let mut group = c.benchmark_group("replan");
    for side in SIDES {
        let cases = situations(&room(side, 0x5eed + side as u64));
        let mut planner = Planner::new();
        let mut i = 0;
        group.bench_with_input(BenchmarkId::from_parameter(side), &cases, |b, cases| {
            b.iter(|| {
                let (map, pose) = &cases[i % cases.len()];
                i += 1;
                black_box(planner.plan(map, *pose, Goal::Nearest(Tile::Uncleaned), passable))
                    .map(|(p, path)| (p, path.len()))
            })
        });
    }
    group.finish();
    let mut group = c.benchmark_group("to_end");
    for side in SIDES {
        // The room's obstacles, all known: the plan threads through them across the room.
        let r = room(side, 0x5eed + side as u64);
        let mut map = TileMap::new(side, side).expect("sizes are in range");
        for (pos, _) in map.clone().iter() {
            if r.cell(pos) == Cell::Fixed {
                map.set(pos, Tile::Obstacle);
            }
        }
        let mut planner = Planner::new();
        let start = Pose::new(0, 0, Heading::North);
        let end = map.end();
        group.bench_function(BenchmarkId::from_parameter(side), |b| {
            b.iter(|| {
                black_box(planner.plan(&map, start, Goal::Tile(end), passable))
                    .map(|(p, path)| (p, path.len()))
            })
        });
    }
    group.finish();
}

/// Times every situation on its own and prints the distribution.
fn distribution() {
    println!("\nReplanning latency over every recorded situation (best of 5 each)");
    println!(
        "{:>8} {:>10} {:>10} {:>10} {:>10} {:>10} {:>12}",
        "room", "situations", "median", "p90", "p99", "max", "expanded/med"
    );
    for side in SIDES {
        let cases = situations(&room(side, 0x5eed + side as u64));
        let mut planner = Planner::new();
        let mut times = Vec::with_capacity(cases.len());
        let mut expanded = Vec::with_capacity(cases.len());
        for (map, pose) in &cases {
            let mut best = f64::MAX;
            for _ in 0..5 {
                let t = Instant::now();
                black_box(planner.plan(map, *pose, Goal::Nearest(Tile::Uncleaned), passable));
                best = best.min(t.elapsed().as_secs_f64() * 1e6);
            }
            times.push(best);
            expanded.push(planner.expanded());
        }
        times.sort_by(f64::total_cmp);
        expanded.sort_unstable();
        let at = |q: f64| times[((times.len() - 1) as f64 * q) as usize];
        println!(
            "{:>8} {:>10} {:>8.1}µs {:>8.1}µs {:>8.1}µs {:>8.1}µs {:>12}",
            format!("{side}x{side}"),
            times.len(),
            at(0.5),
            at(0.9),
            at(0.99),
            at(1.0),
            expanded[expanded.len() / 2]
        );
    }
}

criterion_group!(planner_benches, benches);

fn main() {
    planner_benches();
    Criterion::default().configure_from_args().final_summary();
    if std::env::args().any(|a| a == "--bench") {
        distribution();
    }
}
