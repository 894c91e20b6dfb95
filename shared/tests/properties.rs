//! Property tests on random rooms up to 40×40: the cleaner cleans exactly what it can reach,
//! always finishes, with the right outcome, within a bounded number of actions.

use proptest::prelude::*;
use shared::sim::{self, Cell, Room};
use shared::{mapfile, Outcome, Pos, Tile};

/// A random room: each tile is fixed with probability `fixed`, mobile with probability
/// `mobile`, free otherwise.
fn rooms() -> impl Strategy<Value = Room> {
    (1usize..=40, 1usize..=40, 0u32..=35, 0u32..=5, any::<u64>()).prop_map(
        |(w, h, fixed, mobile, seed)| {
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
        },
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn r_floor_clean_r_obstacle_every_reachable_tile_and_nothing_else(room in rooms()) {
        let limit = sim::action_limit(room.width(), room.height());
        let report = sim::run(&room, None, limit, |c, i| c.handle(i))
            .map_err(|e| TestCaseError::fail(format!("{e}\n{}", room.render())))?;
        prop_assert_eq!(report.cleaned_tiles, report.reachable_tiles, "\n{}", room.render());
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
    }

    #[test]
    fn r_map_a_second_run_from_the_saved_map_learns_the_same_map(room in rooms()) {
        let limit = sim::action_limit(room.width(), room.height());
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

    #[test]
    fn map_files_round_trip(room in rooms()) {
        let limit = sim::action_limit(room.width(), room.height());
        let report = sim::run(&room, None, limit, |c, i| c.handle(i)).unwrap();
        let text = mapfile::render(&report.map);
        prop_assert_eq!(mapfile::parse(&text).unwrap(), report.map.clone());
        prop_assert_eq!(report.map.get(Pos::new(0, 0)), Some(Tile::Cleaned));
    }

    #[test]
    fn rooms_never_panic_on_any_text(text in "[.#m\\n]{0,120}|\\PC{0,60}") {
        if let Ok(room) = Room::parse(&text) {
            prop_assert_eq!(Room::parse(&room.render()).unwrap(), room);
        }
    }
}
