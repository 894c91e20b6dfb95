//! Coverage report: how many actions the cleaner spends per cleaned tile, over a generated
//! set of rooms. Run with `cargo bench -p shared --bench coverage`.
//!
//! - Empty rooms of many sizes, against a back-and-forth sweep in horizontal lanes.
//! - Rooms with 10–20% random furniture, 40 of each size and share, in two kinds: small pieces
//!   (1×1 to 4×3 tiles: chairs, stools, bins) and large ones (2×2 to 6×4: tables, beds, sofas).
//!
//! Every run must clean 100% of the reachable tiles; the report says so or fails. Beside the
//! actions per cleaned tile it shows where they go: the sweep (until the first recheck round)
//! and the recheck rounds that R-AvoidMobile asks for, and the ratio to a floor no cleaner
//! that senses obstacles only by bumping can beat: one forward move per cleaned tile but the
//! start, plus a forward move and a back-up per bump.

use shared::sim::{self, Cell, Room};
use shared::{Output, Tile};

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

#[derive(Clone, Copy)]
enum Furniture {
    Small,
    Large,
}

/// A room with furniture covering `share` (0..1) of its floor, never on the start or end.
fn furnished(w: usize, h: usize, share: f64, kind: Furniture, rng: &mut Rng) -> Room {
    let mut cells = vec![Cell::Free; w * h];
    let target = (share * (w * h) as f64).round() as usize;
    let mut covered = 0;
    let mut tries = 0;
    while covered < target && tries < 10_000 {
        tries += 1;
        let (fw, fh) = match kind {
            Furniture::Small => (1 + rng.below(4), 1 + rng.below(3)),
            Furniture::Large => (2 + rng.below(5), 2 + rng.below(3)),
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
        let touches_corner = |x: usize, y: usize| (x <= 1 && y <= 1) || (x + 2 >= w && y + 2 >= h);
        if (y0..y0 + fh).any(|y| (x0..x0 + fw).any(|x| touches_corner(x, y))) {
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
    Room::from_cells(w, h, cells).expect("sizes are in range")
}

/// A run, with the actions spent before the first recheck round.
fn run(room: &Room) -> (sim::Report, usize) {
    let mut sweep_actions = None;
    let mut actions = 0;
    let report = sim::run(
        room,
        None,
        sim::action_limit(room.width(), room.height()),
        |c, i| {
            let out = c.handle(i)?;
            for o in &out {
                match o {
                    Output::Act(_) => actions += 1,
                    Output::Tile {
                        tile: Tile::Rechecking,
                        ..
                    } if sweep_actions.is_none() => sweep_actions = Some(actions),
                    _ => {}
                }
            }
            Ok(out)
        },
    )
    .expect("the run finishes");
    assert_eq!(
        report.cleaned_tiles,
        report.reachable_tiles,
        "\n{}",
        room.render()
    );
    let sweep = sweep_actions.unwrap_or(report.actions.len());
    (report, sweep)
}

fn main() {
    // `cargo test --benches` runs benches once with --bench absent; keep that quick.
    let quick = !std::env::args().any(|a| a == "--bench");
    println!("Empty rooms: actions against a back-and-forth sweep");
    println!(
        "{:>8} {:>8} {:>8} {:>7}",
        "room", "actions", "sweep", "ratio"
    );
    let mut worst: f64 = 0.0;
    let sizes: &[(usize, usize)] = if quick {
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
            (64, 64),
            (100, 100),
        ]
    };
    for &(w, h) in sizes {
        let room = Room::from_cells(w, h, vec![Cell::Free; w * h]).expect("sizes are in range");
        let (report, _) = run(&room);
        let sweep = sim::sweep_actions(w as u16, h as u16);
        let ratio = if sweep == 0 {
            1.0
        } else {
            report.actions.len() as f64 / sweep as f64
        };
        worst = worst.max(ratio);
        println!(
            "{:>8} {:>8} {:>8} {:>7.3}",
            format!("{w}x{h}"),
            report.actions.len(),
            sweep,
            ratio
        );
    }
    println!("worst ratio to the sweep: {worst:.3}\n");

    println!("Rooms with random furniture: per cleaned tile");
    println!(
        "{:>6} {:>8} {:>6} {:>9} {:>7} {:>8} {:>7} {:>7} {:>9}",
        "kind", "room", "share", "act/tile", "sweep", "recheck", "turns", "bumps", "vs floor"
    );
    let mut rng = Rng(0x2018_5eed);
    let sizes: &[usize] = if quick { &[12] } else { &[10, 20, 30, 40] };
    let rooms_each = if quick { 4 } else { 40 };
    for kind in [Furniture::Small, Furniture::Large] {
        let (mut all_actions, mut all_cleaned, mut all_floor) = (0usize, 0usize, 0usize);
        let mut per_room = Vec::new();
        for &side in sizes {
            for share in [0.10, 0.15, 0.20] {
                let (mut actions, mut cleaned, mut sweep, mut turns, mut bumps, mut floor) =
                    (0, 0, 0, 0, 0, 0);
                for _ in 0..rooms_each {
                    let room = furnished(side, side, share, kind, &mut rng);
                    let (r, s) = run(&room);
                    actions += r.actions.len();
                    cleaned += r.cleaned_tiles;
                    sweep += s;
                    turns += r.turns;
                    bumps += r.bumps;
                    floor += r.cleaned_tiles - 1 + 2 * r.bumps;
                    per_room.push(r.actions.len() as f64 / r.cleaned_tiles as f64);
                }
                all_actions += actions;
                all_cleaned += cleaned;
                all_floor += floor;
                let per = |n: usize| n as f64 / cleaned as f64;
                println!(
                    "{:>6} {:>8} {:>5.0}% {:>9.3} {:>7.3} {:>8.3} {:>7.3} {:>7.3} {:>9.3}",
                    match kind {
                        Furniture::Small => "small",
                        Furniture::Large => "large",
                    },
                    format!("{side}x{side}"),
                    share * 100.0,
                    per(actions),
                    per(sweep),
                    per(actions - sweep),
                    per(turns),
                    per(bumps),
                    actions as f64 / floor as f64,
                );
            }
        }
        per_room.sort_by(f64::total_cmp);
        println!(
            "  all: {:.3} actions per cleaned tile (median room {:.3}, worst {:.3}), {:.3} × the floor; 100% of reachable tiles cleaned",
            all_actions as f64 / all_cleaned as f64,
            per_room[per_room.len() / 2],
            per_room[per_room.len() - 1],
            all_actions as f64 / all_floor as f64,
        );
    }
}
