//! The planner allocates nothing per plan once it has seen a map of that size: the cleaner
//! replans after every bump, and the browser previews whole runs.

use shared::planner::{Goal, Planner};
use shared::sim::{self, Cell, Room};
use shared::{Heading, Pose, Tile};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn replanning_allocates_nothing_after_the_first_plan() {
    let side = 60;
    let cells = (0..side * side)
        .map(|i| if i % 7 == 3 { Cell::Fixed } else { Cell::Free })
        .collect();
    let room = Room::from_cells(side, side, cells).unwrap();
    // A half-cleaned map, as the cleaner has it mid-run.
    let report = sim::run(&room, None, 1_000_000, |c, i| c.handle(i)).unwrap();
    let mut map = report.map.clone();
    for (pos, tile) in report.map.iter() {
        if tile == Tile::Cleaned && pos.y > 30 {
            map.set(pos, Tile::Uncleaned);
        }
    }
    let passable = |t: Tile| matches!(t, Tile::Uncleaned | Tile::Cleaned);
    let mut planner = Planner::new();
    let from = Pose::new(0, 0, Heading::North);
    // Warm up: the first plan sizes the buffers.
    let first = planner
        .plan(&map, from, Goal::Nearest(Tile::Uncleaned), passable)
        .map(|(p, path)| (p, path.len()));
    assert!(first.is_some());
    planner.plan(&map, from, Goal::Tile(map.end()), passable);
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for _ in 0..20 {
        let near = planner.plan(&map, from, Goal::Nearest(Tile::Uncleaned), passable);
        assert!(near.is_some());
        let far = planner.plan(&map, from, Goal::Tile(map.end()), passable);
        assert!(far.is_some_and(|(_, path)| path.len() >= 2 * (side - 1)));
    }
    assert_eq!(ALLOCATIONS.load(Ordering::Relaxed) - before, 0);
}
