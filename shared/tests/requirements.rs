//! The cleaner against the requirements, stepped one action at a time against rooms whose
//! truth is known, as the 2018 tests did, but instantly. Tests are named after the
//! requirement ids in the team's requirements.

use shared::planner::{Goal, Planner};
use shared::sim::{self, Room};
use shared::{
    Action, Cleaner, CleanerError, Heading, Input, Outcome, Output, Pos, Pose, Tile, TileMap,
};

fn room(text: &str) -> Room {
    Room::parse(text).unwrap()
}

fn simulate(room: &Room, saved: Option<TileMap>) -> sim::Report {
    sim::run(
        room,
        saved,
        shared::sweep::action_limit(room.width(), room.height()),
        |c, i| c.handle(i),
    )
    .unwrap()
}

fn acts(outputs: &[Output]) -> Vec<Action> {
    outputs
        .iter()
        .filter_map(|o| match o {
            Output::Act(a) => Some(*a),
            _ => None,
        })
        .collect()
}

fn tiles(outputs: &[Output]) -> Vec<(Pos, Tile)> {
    outputs
        .iter()
        .filter_map(|o| match o {
            Output::Tile { pos, tile } => Some((*pos, *tile)),
            _ => None,
        })
        .collect()
}

fn rows(map: &TileMap) -> Vec<String> {
    map.rows().collect()
}

/// Whether a `0` tile can be reached from `from` over the cleaner's own map.
fn uncleaned_reachable(map: &TileMap, from: Pose) -> bool {
    let passable = |t: Tile| matches!(t, Tile::Uncleaned | Tile::Cleaned | Tile::Rechecking);
    Planner::new()
        .plan(map, from, Goal::Nearest(Tile::Uncleaned), passable)
        .is_some()
}

#[test]
fn r_floor_clean_empty_8x8_room_in_87_actions() {
    let report = simulate(&room(&"........\n".repeat(8)), None);
    assert_eq!(report.outcome, Outcome::Completed);
    assert_eq!(report.cleaned_tiles, 64);
    assert_eq!(report.actions.len(), 87);
    assert_eq!(report.actions.len(), shared::sweep::sweep_actions(8, 8));
    assert_eq!(report.bumps, 0);
}

#[test]
fn r_floor_clean_sweeps_in_lanes_and_checks_the_map_after_every_step() {
    let mut cleaner = Cleaner::new(3, 3).unwrap();
    let out = cleaner.handle(Input::Start { saved: None }).unwrap();
    assert_eq!(tiles(&out), vec![(Pos::new(0, 0), Tile::Cleaned)]);
    assert_eq!(acts(&out), vec![Action::TurnRight]);
    // The expected map after each completed action of a 3×3 sweep.
    let steps: [(&[&str], Option<Action>); 12] = [
        (&["100", "000", "000"], Some(Action::Forward)),
        (&["110", "000", "000"], Some(Action::Forward)),
        (&["111", "000", "000"], Some(Action::TurnRight)),
        (&["111", "000", "000"], Some(Action::Forward)),
        (&["111", "001", "000"], Some(Action::TurnRight)),
        (&["111", "001", "000"], Some(Action::Forward)),
        (&["111", "011", "000"], Some(Action::Forward)),
        (&["111", "111", "000"], Some(Action::TurnLeft)),
        (&["111", "111", "000"], Some(Action::Forward)),
        (&["111", "111", "100"], Some(Action::TurnLeft)),
        (&["111", "111", "100"], Some(Action::Forward)),
        (&["111", "111", "110"], Some(Action::Forward)),
    ];
    for (i, (map, next)) in steps.iter().enumerate() {
        let out = cleaner.handle(Input::Done).unwrap();
        assert_eq!(rows(cleaner.map()), *map, "after step {i}");
        assert_eq!(acts(&out).first().copied(), *next, "after step {i}");
    }
    // The last lane ends on the end-point.
    let out = cleaner.handle(Input::Done).unwrap();
    assert_eq!(cleaner.pose().pos, Pos::new(2, 2));
    assert!(out.contains(&Output::Finished {
        outcome: Outcome::Completed,
        saved: Some(TileMap::new(3, 3).unwrap()),
    }));
}

#[test]
fn r_floor_clean_a_room_taller_than_wide_sweeps_in_columns() {
    // 3×7: in rows 1 + 2 + 6 × (3 + 2) = 33; in columns two turns to face south, then
    // 6 + 3 + 6 + 3 + 6 = 26.
    let report = simulate(&room(&"...\n".repeat(7)), None);
    assert_eq!(report.outcome, Outcome::Completed);
    assert_eq!(report.cleaned_tiles, 21);
    assert_eq!(report.actions.len(), 26);
    assert_eq!(report.actions.len(), shared::sweep::sweep_actions(3, 7));
    assert_eq!(
        &report.actions[..3],
        [Action::TurnRight, Action::TurnRight, Action::Forward]
    );
}

#[test]
fn r_floor_clean_every_reachable_tile_and_pockets_are_skipped() {
    let r = room(
        "........\n\
         ...#....\n\
         ..#.#...\n\
         ...#....\n\
         ........\n",
    );
    let report = simulate(&r, None);
    assert_eq!(report.outcome, Outcome::Completed);
    assert_eq!(report.reachable_tiles, 40 - 5);
    assert_eq!(report.cleaned_tiles, report.reachable_tiles);
    assert_eq!(report.cleaned_unreachable, 0);
    assert_eq!(
        report.map.get(Pos::new(3, 2)),
        Some(Tile::Uncleaned),
        "the pocket"
    );
    assert_eq!(report.end_tile, [7, 4]);
}

#[test]
fn r_avoid_fix_blocked_move_marks_the_tile_and_replans_around_it() {
    let mut cleaner = Cleaner::new(3, 3).unwrap();
    assert_eq!(
        acts(&cleaner.handle(Input::Start { saved: None }).unwrap()),
        [Action::TurnRight]
    );
    assert_eq!(
        acts(&cleaner.handle(Input::Done).unwrap()),
        [Action::Forward]
    );
    let out = cleaner.handle(Input::Blocked).unwrap();
    assert_eq!(tiles(&out), vec![(Pos::new(1, 0), Tile::Detected)]);
    assert_eq!(
        acts(&out),
        [Action::BackUp],
        "back up to realign after a bump"
    );
    assert_eq!(cleaner.pose(), Pose::new(0, 0, Heading::East));
    cleaner.handle(Input::Done).unwrap();
    let ahead = cleaner.planned_tiles();
    assert!(!ahead.is_empty());
    assert!(
        !ahead.contains(&Pos::new(1, 0)),
        "the new plan avoids the tile: {ahead:?}"
    );
}

#[test]
fn r_avoid_fix_fixed_obstacles_end_as_x_and_are_avoided() {
    let r = room(
        "......\n\
         .##...\n\
         .##..#\n\
         ......\n",
    );
    let report = simulate(&r, None);
    assert_eq!(report.outcome, Outcome::Completed);
    assert_eq!(report.cleaned_tiles, report.reachable_tiles);
    for (x, y) in [(1, 1), (2, 1), (1, 2), (2, 2), (5, 2)] {
        assert_eq!(
            report.map.get(Pos::new(x, y)),
            Some(Tile::Obstacle),
            "({x},{y})"
        );
    }
    // Each bumped obstacle is bumped once when found and once when rechecked, never more.
    assert!(report.bumps <= 2 * 5, "{} bumps", report.bumps);
    assert_eq!(report.bumps, report.backups);
}

#[test]
fn r_avoid_mobile_first_block_marks_t_and_a_free_recheck_cleans_it() {
    let r = room("m...\n....\n".replace("m...", ".m..").as_str());
    let mut cleaner = Cleaner::new(4, 2).unwrap();
    cleaner.handle(Input::Start { saved: None }).unwrap();
    cleaner.handle(Input::Done).unwrap(); // turned east
    let out = cleaner.handle(Input::Blocked).unwrap(); // the mobile obstacle
    assert_eq!(tiles(&out), vec![(Pos::new(1, 0), Tile::Detected)]);
    let report = simulate(&r, None);
    assert_eq!(report.map.get(Pos::new(1, 0)), Some(Tile::Cleaned));
    assert_eq!(report.cleaned_tiles, 8);
    assert_eq!(report.bumps, 1);
    assert_eq!(
        report.saved.unwrap().count(Tile::Obstacle),
        0,
        "it was not an obstacle"
    );
}

#[test]
fn r_avoid_mobile_t_becomes_p_only_when_no_0_tile_is_reachable() {
    let r = room(
        ".....\n\
         .#m..\n\
         ...#.\n\
         .m...\n",
    );
    let mut rechecks = 0;
    let report = sim::run(&r, None, 10_000, |c, i| {
        let before = c.map().clone();
        let out = c.handle(i)?;
        let to_p: Vec<_> = tiles(&out)
            .into_iter()
            .filter(|&(pos, t)| t == Tile::Rechecking && before.get(pos) == Some(Tile::Detected))
            .collect();
        if !to_p.is_empty() {
            rechecks += 1;
            assert!(
                !uncleaned_reachable(&before, c.pose()),
                "a 0 tile was still reachable"
            );
            assert_eq!(
                to_p.len(),
                before.count(Tile::Detected),
                "every t becomes p at once"
            );
        }
        Ok(out)
    })
    .unwrap();
    assert!(rechecks >= 1);
    assert_eq!(report.outcome, Outcome::Completed);
    assert_eq!(report.cleaned_tiles, report.reachable_tiles);
    assert_eq!(report.map.get(Pos::new(2, 1)), Some(Tile::Cleaned));
    assert_eq!(report.map.get(Pos::new(1, 3)), Some(Tile::Cleaned));
    assert_eq!(report.map.get(Pos::new(1, 1)), Some(Tile::Obstacle));
    assert_eq!(report.map.get(Pos::new(3, 2)), Some(Tile::Obstacle));
}

#[test]
fn r_avoid_mobile_a_p_tile_that_blocks_again_becomes_x() {
    // Drive by hand: a 2×1 room whose east tile always blocks.
    let mut cleaner = Cleaner::new(3, 1).unwrap();
    cleaner.handle(Input::Start { saved: None }).unwrap(); // turn east
    cleaner.handle(Input::Done).unwrap(); // forward
    let out = cleaner.handle(Input::Blocked).unwrap();
    assert_eq!(tiles(&out), vec![(Pos::new(1, 0), Tile::Detected)]);
    // After backing up no 0 tile is reachable: the t becomes p, and the robot tries it again.
    let out = cleaner.handle(Input::Done).unwrap();
    assert_eq!(tiles(&out), vec![(Pos::new(1, 0), Tile::Rechecking)]);
    assert_eq!(acts(&out), [Action::Forward]);
    let out = cleaner.handle(Input::Blocked).unwrap();
    assert_eq!(tiles(&out), vec![(Pos::new(1, 0), Tile::Obstacle)]);
    // It cuts the end-point off: before giving up, tried once more (a mover may have gone).
    let out = cleaner.handle(Input::Done).unwrap();
    assert_eq!(tiles(&out), vec![(Pos::new(1, 0), Tile::Rechecking)]);
    assert_eq!(acts(&out), [Action::Forward]);
    let out = cleaner.handle(Input::Blocked).unwrap();
    assert_eq!(tiles(&out), vec![(Pos::new(1, 0), Tile::Obstacle)]);
    let out = cleaner.handle(Input::Done).unwrap();
    assert!(out.contains(&Output::Finished {
        outcome: Outcome::EndUnreachable,
        saved: None
    }));
}

#[test]
fn r_obstacle_a_bar_across_the_room_ends_with_end_point_unreachable() {
    let r = room(
        "......\n\
         ......\n\
         ######\n\
         ......\n",
    );
    let report = simulate(&r, None);
    assert_eq!(report.outcome, Outcome::EndUnreachable);
    assert_eq!(report.reachable_tiles, 12);
    assert_eq!(
        report.cleaned_tiles, 12,
        "everything it could reach is cleaned first"
    );
    assert!(report.saved.is_none());
    assert_eq!(rows(&report.map)[2], "xxxxxx");
}

#[test]
fn r_obstacle_a_vertical_bar_and_a_cut_off_region() {
    let r = room(
        "...#..\n\
         ...#..\n\
         ...#..\n\
         ...#..\n",
    );
    let report = simulate(&r, None);
    assert_eq!(report.outcome, Outcome::EndUnreachable);
    assert_eq!(report.cleaned_tiles, 12);
    assert_eq!(report.cleaned_unreachable, 0);
    assert!(report.map.get(Pos::new(5, 3)) == Some(Tile::Uncleaned));
}

#[test]
fn r_obstacle_a_mobile_obstacle_in_a_gap_is_not_taken_for_a_bar() {
    let r = room(
        "......\n\
         ......\n\
         ##m###\n\
         ......\n",
    );
    let report = simulate(&r, None);
    assert_eq!(report.outcome, Outcome::Completed);
    assert_eq!(report.cleaned_tiles, 19);
}

#[test]
fn r_end_the_run_ends_on_the_end_point_after_cleaning_all_it_can() {
    let r = room(
        ".....\n\
         ..#..\n\
         .....\n",
    );
    let mut finished_with_clean = None;
    let report = sim::run(&r, None, 10_000, |c, i| {
        let out = c.handle(i)?;
        if out.iter().any(|o| matches!(o, Output::Finished { .. })) {
            finished_with_clean = Some((c.map().count(Tile::Cleaned), c.pose().pos));
        }
        Ok(out)
    })
    .unwrap();
    assert_eq!(report.outcome, Outcome::Completed);
    assert_eq!(finished_with_clean, Some((14, Pos::new(4, 2))));
    assert_eq!(report.end_tile, [4, 2]);
}

#[test]
fn r_end_a_one_tile_room_is_done_at_once() {
    let mut cleaner = Cleaner::new(1, 1).unwrap();
    let out = cleaner.handle(Input::Start { saved: None }).unwrap();
    assert!(acts(&out).is_empty());
    assert!(out.contains(&Output::Finished {
        outcome: Outcome::Completed,
        saved: Some(TileMap::new(1, 1).unwrap())
    }));
}

#[test]
fn r_map_saved_on_completion_with_obstacles_as_x_and_the_rest_as_0() {
    let r = room(
        ".....\n\
         .m#..\n\
         .....\n",
    );
    let report = simulate(&r, None);
    assert_eq!(report.outcome, Outcome::Completed);
    let saved = report.saved.unwrap();
    assert_eq!(rows(&saved), vec!["00000", "00x00", "00000"]);
}

#[test]
fn r_map_nothing_to_save_when_stopped_or_when_the_end_is_unreachable() {
    let mut cleaner = Cleaner::new(4, 4).unwrap();
    cleaner.handle(Input::Start { saved: None }).unwrap();
    cleaner.handle(Input::Done).unwrap();
    let out = cleaner.handle(Input::Stop).unwrap();
    assert_eq!(
        out,
        vec![Output::Finished {
            outcome: Outcome::Stopped,
            saved: None
        }]
    );
    assert!(!cleaner.is_running());
    assert_eq!(cleaner.handle(Input::Done), Err(CleanerError::NotRunning));
    assert_eq!(cleaner.handle(Input::Stop), Err(CleanerError::NotRunning));
    let report = simulate(&room("..\n##\n..\n"), None);
    assert_eq!(report.outcome, Outcome::EndUnreachable);
    assert!(report.saved.is_none());
}

#[test]
fn r_map_the_saved_map_spares_the_bumps_of_finding_obstacles_again() {
    let r = room(
        "........\n\
         ..##....\n\
         ..##..#.\n\
         ......#.\n\
         .#......\n\
         ........\n",
    );
    let first = simulate(&r, None);
    let saved = first.saved.clone().unwrap();
    let second = simulate(&r, Some(saved.clone()));
    assert_eq!(second.outcome, Outcome::Completed);
    assert_eq!(second.cleaned_tiles, second.reachable_tiles);
    assert_eq!(
        second.saved.as_ref(),
        Some(&saved),
        "the same map is learned"
    );
    // Known obstacles are bumped only when rechecked, at most once each, never found again.
    assert!(
        second.bumps < first.bumps,
        "{} vs {}",
        second.bumps,
        first.bumps
    );
    assert!(second.bumps <= saved.count(Tile::Obstacle));
    assert!(second.actions.len() < first.actions.len());
}

#[test]
fn r_map_saved_obstacles_are_tried_once_on_the_way_not_in_a_round_at_the_end() {
    let r = room(
        "........\n\
         ..##....\n\
         ..##..#.\n\
         ......#.\n\
         ........\n",
    );
    let saved = simulate(&r, None).saved.unwrap();
    let mut rounds = 0;
    let report = sim::run(&r, Some(saved.clone()), 10_000, |c, i| {
        let out = c.handle(i)?;
        rounds += tiles(&out)
            .iter()
            .filter(|&&(_, t)| t == Tile::Rechecking || t == Tile::Detected)
            .count();
        Ok(out)
    })
    .unwrap();
    assert_eq!(rounds, 0, "no saved obstacle is found again or rechecked");
    assert_eq!(report.outcome, Outcome::Completed);
    assert_eq!(report.cleaned_tiles, report.reachable_tiles);
    // Every saved obstacle here touches the floor, and each is bumped exactly once.
    assert_eq!(report.bumps, saved.count(Tile::Obstacle));
    assert_eq!(report.saved, Some(saved));
}

/// The tiles the robot stands on after each action of a run (a bump leaves it where it was),
/// and the tries of obstacles: where from, and into which tile.
fn trace(room: &Room, report: &sim::Report) -> (Vec<Pos>, Vec<(Pos, Pos)>) {
    let (w, h) = (room.width(), room.height());
    let mut pose = Pose::new(0, 0, Heading::North);
    let (mut tiles, mut tries) = (vec![pose.pos], Vec::new());
    for &action in &report.actions {
        let next = pose.after(action, w, h).unwrap_or(pose);
        if action == Action::Forward && room.cell(next.pos) == sim::Cell::Fixed {
            tries.push((pose.pos, next.pos));
            continue; // the back-up that follows leaves it here
        }
        pose = next;
        tiles.push(pose.pos);
    }
    tiles.dedup();
    (tiles, tries)
}

#[test]
fn r_map_an_alcove_off_the_lane_is_cleaned_as_the_lane_passes_it() {
    // (2,1) is a dead end below the first lane: taken at once, it is a step there and back;
    // left for later, a drive back.
    let r = room(
        "......\n\
         .#.#..\n\
         .###..\n\
         ......\n",
    );
    let saved = simulate(&r, None).saved.unwrap();
    let second = simulate(&r, Some(saved));
    assert_eq!(second.cleaned_tiles, second.reachable_tiles);
    let (tiles, tries) = trace(&r, &second);
    let at = tiles.iter().position(|&p| p == Pos::new(2, 0)).unwrap();
    assert_eq!(
        &tiles[at..at + 3],
        &[Pos::new(2, 0), Pos::new(2, 1), Pos::new(2, 0)],
        "{tiles:?}"
    );
    // The three obstacles around the alcove are tried from it, while the robot is there.
    let from_alcove: Vec<Pos> = tries
        .iter()
        .filter(|&&(from, _)| from == Pos::new(2, 1))
        .map(|&(_, into)| into)
        .collect();
    assert_eq!(from_alcove.len(), 3, "{tries:?}");
}

#[test]
fn r_map_a_second_run_sweeps_in_columns_where_that_route_is_cheaper() {
    // Bars from the top wall down to the bottom row: in rows, every lane is cut short; in
    // columns, each column is one lane.
    let r = room(
        ".#.#.#..\n\
         .#.#.#..\n\
         .#.#.#..\n\
         .#.#.#..\n\
         .#.#.#..\n\
         ........\n",
    );
    let first = simulate(&r, None);
    let second = simulate(&r, first.saved.clone());
    assert_eq!(second.cleaned_tiles, second.reachable_tiles);
    // The first lane runs down the first column, not along the top row.
    let (tiles, _) = trace(&r, &second);
    assert_eq!(
        &tiles[..3],
        &[Pos::new(0, 0), Pos::new(0, 1), Pos::new(0, 2)]
    );
    assert!(
        second.actions.len() < first.actions.len(),
        "{} vs {}",
        second.actions.len(),
        first.actions.len()
    );
}

#[test]
fn r_map_an_obstacle_that_has_gone_is_cleaned_and_forgotten() {
    let r = room(
        "......\n\
         ......\n\
         ......\n",
    );
    // The saved map remembers a bar across the room that has since been taken away.
    let mut saved = TileMap::new(6, 3).unwrap();
    for x in 0..6 {
        saved.set(Pos::new(x, 1), Tile::Obstacle);
    }
    let report = simulate(&r, Some(saved));
    assert_eq!(report.outcome, Outcome::Completed);
    assert_eq!(report.cleaned_tiles, 18);
    assert_eq!(report.saved.unwrap().count(Tile::Obstacle), 0);
}

#[test]
fn r_map_a_saved_map_of_another_size_is_refused() {
    let mut cleaner = Cleaner::new(4, 4).unwrap();
    let err = cleaner
        .handle(Input::Start {
            saved: Some(TileMap::new(5, 4).unwrap()),
        })
        .unwrap_err();
    assert!(matches!(err, CleanerError::MapSize { found_width: 5, .. }));
    assert!(!cleaner.is_running());
}

#[test]
fn inputs_out_of_turn_are_refused_and_change_nothing() {
    let mut cleaner = Cleaner::new(4, 4).unwrap();
    assert_eq!(cleaner.handle(Input::Done), Err(CleanerError::NotRunning));
    assert_eq!(
        cleaner.handle(Input::Blocked),
        Err(CleanerError::NothingPending)
    );
    cleaner.handle(Input::Start { saved: None }).unwrap();
    assert_eq!(
        cleaner.handle(Input::Start { saved: None }),
        Err(CleanerError::AlreadyRunning)
    );
    // The first action is a turn: it cannot be blocked.
    assert_eq!(
        cleaner.handle(Input::Blocked),
        Err(CleanerError::NotAForwardMove(Action::TurnRight))
    );
    assert_eq!(cleaner.pending(), Some(Action::TurnRight));
    assert_eq!(rows(cleaner.map())[0], "1000");
}
