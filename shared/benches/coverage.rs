//! Coverage report: how many actions the cleaner spends per cleaned tile, over a generated
//! set of rooms. Run with `cargo bench -p shared --bench coverage`.
//!
//! - Empty rooms of many sizes, against a back-and-forth sweep in horizontal lanes.
//! - Rooms with 10–20% random furniture (rectangles of 1×1 to 4×3 tiles), 40 of each size.
//!
//! Every run must clean 100% of the reachable tiles; the report says so or fails.

use shared::sim::{self, Cell, Room};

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

/// A room with furniture covering `share` (0..1) of its floor, never on the start or end.
fn furnished(w: usize, h: usize, share: f64, rng: &mut Rng) -> Room {
    let mut cells = vec![Cell::Free; w * h];
    let target = (share * (w * h) as f64).round() as usize;
    let mut covered = 0;
    let mut tries = 0;
    while covered < target && tries < 10_000 {
        tries += 1;
        let (fw, fh) = (1 + rng.below(4), 1 + rng.below(3));
        let (fw, fh) = if rng.below(2) == 0 { (fw, fh) } else { (fh, fw) };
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

fn run(room: &Room) -> sim::Report {
    let report = sim::run(room, None, sim::action_limit(room.width(), room.height()), |c, i| {
        c.handle(i)
    })
    .expect("the run finishes");
    assert_eq!(report.cleaned_tiles, report.reachable_tiles, "\n{}", room.render());
    report
}

fn main() {
    // `cargo test --benches` runs benches once with --bench absent; keep that quick.
    let quick = !std::env::args().any(|a| a == "--bench");
    println!("Empty rooms: actions against a back-and-forth sweep");
    println!("{:>8} {:>8} {:>8} {:>7}", "room", "actions", "sweep", "ratio");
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
        let report = run(&room);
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

    println!("Rooms with random furniture: actions per cleaned tile");
    println!(
        "{:>8} {:>6} {:>6} {:>9} {:>7} {:>7} {:>7}",
        "room", "share", "rooms", "act/tile", "fwd", "turns", "bumps"
    );
    let mut rng = Rng(0x2018_5eed);
    let (mut all_actions, mut all_cleaned) = (0usize, 0usize);
    let mut per_room = Vec::new();
    let sizes: &[usize] = if quick { &[12] } else { &[10, 20, 30, 40] };
    let rooms_each = if quick { 4 } else { 40 };
    for &side in sizes {
        for share in [0.10, 0.15, 0.20] {
            let (mut actions, mut cleaned, mut fwd, mut turns, mut bumps) = (0, 0, 0, 0, 0);
            for _ in 0..rooms_each {
                let room = furnished(side, side, share, &mut rng);
                let r = run(&room);
                actions += r.actions.len();
                cleaned += r.cleaned_tiles;
                fwd += r.forward;
                turns += r.turns;
                bumps += r.bumps;
                per_room.push(r.actions.len() as f64 / r.cleaned_tiles as f64);
            }
            all_actions += actions;
            all_cleaned += cleaned;
            let per = |n: usize| n as f64 / cleaned as f64;
            println!(
                "{:>8} {:>5.0}% {:>6} {:>9.3} {:>7.3} {:>7.3} {:>7.3}",
                format!("{side}x{side}"),
                share * 100.0,
                rooms_each,
                per(actions),
                per(fwd),
                per(turns),
                per(bumps)
            );
        }
    }
    per_room.sort_by(f64::total_cmp);
    println!(
        "all furnished rooms: {:.3} actions per cleaned tile (median room {:.3}, worst {:.3}); 100% of reachable tiles cleaned",
        all_actions as f64 / all_cleaned as f64,
        per_room[per_room.len() / 2],
        per_room[per_room.len() - 1],
    );
}
