//! Property tests on random rooms up to 40×40: the cleaner cleans exactly what it can reach,
//! always finishes, with the right outcome, within a bounded number of actions.

use proptest::prelude::*;
use shared::sim::{self, Cell, Room};
use shared::{mapfile, Outcome, Pos, Tile, TileMap};

/// A random room: each tile is fixed with probability `fixed`, mobile with probability
/// `mobile`, free otherwise.
fn rooms() -> impl Strategy<Value = Room> {
    (1usize..=40, 1usize..=40, 0u32..=35, 0u32..=5, any::<u64>())
        .prop_map(|(w, h, fixed, mobile, seed)| room(w, h, fixed, mobile, seed))
}

/// A random room without mobile obstacles.
fn fixed_rooms() -> impl Strategy<Value = Room> {
    (1usize..=40, 1usize..=40, 0u32..=35, any::<u64>())
        .prop_map(|(w, h, fixed, seed)| room(w, h, fixed, 0, seed))
}

/// Two random rooms of one size: the room a map was saved in, and the room as it is now.
fn changed_rooms() -> impl Strategy<Value = (Room, Room)> {
    (
        1usize..=30,
        1usize..=30,
        0u32..=35,
        0u32..=5,
        any::<u64>(),
        any::<u64>(),
    )
        .prop_map(|(w, h, fixed, mobile, a, b)| {
            (room(w, h, fixed, mobile, a), room(w, h, fixed, mobile, b))
        })
}

/// A map of any size up to 40×40, each tile any of the five.
fn maps() -> impl Strategy<Value = TileMap> {
    (1usize..=40, 1usize..=40).prop_flat_map(|(w, h)| {
        let tile = prop_oneof![
            Just(Tile::Uncleaned),
            Just(Tile::Cleaned),
            Just(Tile::Detected),
            Just(Tile::Rechecking),
            Just(Tile::Obstacle),
        ];
        proptest::collection::vec(tile, w * h).prop_map(move |tiles| {
            let mut map = TileMap::new(w, h).unwrap();
            for (i, tile) in tiles.into_iter().enumerate() {
                map.set(Pos::new((i % w) as u16, (i / w) as u16), tile);
            }
            map
        })
    })
}

fn room(w: usize, h: usize, fixed: u32, mobile: u32, seed: u64) -> Room {
    let mut state = seed | 1;
    let mut next = move || {
        // xorshift: cheap and reproducible from the seed proptest shrinks.
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state % 100) as u32
    };
    let cells = (0..w * h)
        .map(|_| {
            let r = next();
            if r < fixed {
                Cell::Fixed
            } else if r < fixed + mobile {
                Cell::Mobile { present: true }
            } else {
                Cell::Free
            }
        })
        .collect();
    Room::from_cells(w, h, cells).unwrap()
}

/// Every reachable tile cleaned, nothing else, and the right outcome within the action bound.
fn cleans_what_it_reaches(room: &Room) -> Result<(), TestCaseError> {
    let limit = shared::sweep::action_limit(room.width(), room.height());
    let report = sim::run(room, None, limit, |c, i| c.handle(i))
        .map_err(|e| TestCaseError::fail(format!("{e}\n{}", room.render())))?;
    prop_assert_eq!(
        report.cleaned_tiles,
        report.reachable_tiles,
        "\n{}",
        room.render()
    );
    prop_assert_eq!(report.cleaned_unreachable, 0);
    if report.end_reachable {
        prop_assert_eq!(report.outcome, Outcome::Completed);
        prop_assert_eq!(report.end_tile, [room.width() - 1, room.height() - 1]);
    } else {
        prop_assert_eq!(report.outcome, Outcome::EndUnreachable);
    }
    prop_assert!(report.actions.len() <= limit);
    // Only fixed obstacles are saved as obstacles; nothing free is claimed blocked.
    if let Some(saved) = &report.saved {
        for (pos, tile) in saved.iter() {
            if tile == Tile::Obstacle {
                prop_assert_eq!(room.cell(pos), Cell::Fixed, "{:?}", pos);
            }
        }
    }
    Ok(())
}

// 300 rooms in all, in two properties of 150, so the two halves run on both cores.
proptest! {
    #![proptest_config(ProptestConfig::with_cases(150))]

    #[test]
    fn r_floor_clean_r_obstacle_every_reachable_tile_and_nothing_else(room in rooms()) {
        cleans_what_it_reaches(&room)?;
    }

    #[test]
    fn r_floor_clean_r_obstacle_every_reachable_tile_and_nothing_else_in_150_more_rooms(room in rooms()) {
        cleans_what_it_reaches(&room)?;
    }
}

// Second runs look ahead by driving the rest of the run on copies of the cleaner, which makes
// each case some hundred times dearer than a first run: fewer cases.
proptest! {
    #![proptest_config(ProptestConfig::with_cases(40))]

    #[test]
    fn r_map_a_second_run_from_the_saved_map_learns_the_same_map(room in rooms()) {
        let limit = shared::sweep::action_limit(room.width(), room.height());
        let first = sim::run(&room, None, limit, |c, i| c.handle(i)).unwrap();
        prop_assume!(first.saved.is_some());
        let saved = first.saved.clone();
        let second = sim::run(&room, saved.clone(), limit, |c, i| c.handle(i)).unwrap();
        prop_assert_eq!(second.outcome, Outcome::Completed);
        prop_assert_eq!(second.cleaned_tiles, second.reachable_tiles);
        prop_assert!(second.bumps <= first.bumps);
        prop_assert_eq!(second.saved, saved);
    }

    #[test]
    fn r_map_a_second_run_cleans_no_less_and_ends_the_same_way(room in rooms()) {
        let limit = shared::sweep::action_limit(room.width(), room.height());
        let first = sim::run(&room, None, limit, |c, i| c.handle(i)).unwrap();
        prop_assume!(first.saved.is_some());
        let second = sim::run(&room, first.saved.clone(), limit, |c, i| c.handle(i)).unwrap();
        prop_assert!(second.cleaned_tiles >= first.cleaned_tiles, "\n{}", room.render());
        prop_assert_eq!(second.outcome, first.outcome);
        prop_assert_eq!(second.end_tile, first.end_tile);
    }

    /// Only where nothing moves: a mobile obstacle blocks each run once, but where it meets the
    /// route decides what the detour costs, and the second run's route is another one. (A
    /// 13×24 room with five mobile obstacles took 530 actions on its first run, 539 on its
    /// second; without them, 440 and 426.)
    #[test]
    fn r_map_a_second_run_costs_no_more_where_nothing_moves(room in fixed_rooms()) {
        let limit = shared::sweep::action_limit(room.width(), room.height());
        let first = sim::run(&room, None, limit, |c, i| c.handle(i)).unwrap();
        prop_assume!(first.saved.is_some());
        let second = sim::run(&room, first.saved.clone(), limit, |c, i| c.handle(i)).unwrap();
        prop_assert!(
            second.actions.len() <= first.actions.len(),
            "{} > {}\n{}",
            second.actions.len(),
            first.actions.len(),
            room.render()
        );
    }

    /// A saved obstacle is tried once where the route passes it; if something blocks it then,
    /// it is still the obstacle the map knew and stays `x` (until a later run finds it gone).
    /// So a mobile obstacle that happens to stand on a saved obstacle's tile counts as fixed
    /// here; every other tile the room now has is cleaned, and the run ends as the room says.
    #[test]
    fn r_map_a_map_saved_in_a_changed_room_never_costs_a_tile_or_the_end(
        (before, now) in changed_rooms()
    ) {
        let limit = shared::sweep::action_limit(now.width(), now.height());
        let first = sim::run(&before, None, limit, |c, i| c.handle(i)).unwrap();
        prop_assume!(first.saved.is_some());
        let saved = first.saved.clone().unwrap();
        let report = sim::run(&now, first.saved, limit, |c, i| c.handle(i))
            .map_err(|e| TestCaseError::fail(format!("{e}\n{}", now.render())))?;
        let (w, h) = (usize::from(now.width()), usize::from(now.height()));
        let cells = saved
            .iter()
            .map(|(pos, tile)| match now.cell(pos) {
                Cell::Mobile { .. } if tile == Tile::Obstacle => Cell::Fixed,
                cell => cell,
            })
            .collect();
        let truth = Room::from_cells(w, h, cells).unwrap();
        let reachable = truth.reachable();
        let show = || format!("\n{}\n{}", before.render(), now.render());
        prop_assert_eq!(report.cleaned_tiles, reachable.iter().filter(|&&r| r).count(), "{}", show());
        for (i, tile) in report.map.tiles().iter().enumerate() {
            prop_assert!(*tile != Tile::Cleaned || reachable[i], "{}", show());
        }
        let expected = if reachable[w * h - 1] {
            Outcome::Completed
        } else {
            Outcome::EndUnreachable
        };
        prop_assert_eq!(report.outcome, expected, "{}", show());
    }

}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn map_files_never_panic_on_any_text(text in "\\PC{0,200}") {
        let _ = mapfile::parse(&text);
    }

    #[test]
    fn map_files_never_panic_on_near_misses(
        w in 0usize..12, h in 0usize..12,
        body in "[01tpx\\n\\r ]{0,150}",
        header in prop_oneof![Just("ddr-map v1"), Just("ddr-map v2"), Just("ddr-map"), Just("")],
    ) {
        let _ = mapfile::parse(&format!("{header} {w}x{h}\n{body}"));
    }

    /// Any map, of any size up to 40×40 with any tiles, reads back as it was written.
    #[test]
    fn map_files_round_trip(map in maps()) {
        let text = mapfile::render(&map);
        prop_assert_eq!(mapfile::parse(&text).unwrap(), map);
    }

    #[test]
    fn rooms_never_panic_on_any_text(text in "[.#m\\n]{0,120}|\\PC{0,60}") {
        if let Ok(room) = Room::parse(&text) {
            prop_assert_eq!(Room::parse(&room.render()).unwrap(), room);
        }
    }
}
