//! The map canvas's work per frame at 100×100 (and 256×256): building the [`Scene`] from the
//! state, and how many rectangles the browser then fills. A frame at 60 Hz has 16.7 ms.

use criterion::{criterion_group, criterion_main, Criterion};
use frontend::draw::Scene;
use shared::{Pos, Tile, TileMap};
use std::hint::black_box;

/// A map half way through a run: the top half swept clean, furniture and bumps scattered over
/// the whole room by a fixed pseudo-random sequence.
fn mid_run(side: u16) -> TileMap {
    let mut map = TileMap::new(usize::from(side), usize::from(side)).expect("size");
    let mut seed = 0x2545_f491_4f6c_dd1d_u64;
    for y in 0..side {
        for x in 0..side {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            let tile = match seed % 100 {
                0..=5 => Tile::Obstacle,
                6..=8 => Tile::Detected,
                9 => Tile::Rechecking,
                _ if y < side / 2 => Tile::Cleaned,
                _ => Tile::Uncleaned,
            };
            map.set(Pos::new(x, y), tile);
        }
    }
    map
}

fn scenes(c: &mut Criterion) {
    for side in [100u16, 256] {
        let map = mid_run(side);
        let scene = Scene::of(&map, 1200.0, 1200.0);
        println!(
            "{side}×{side}: {} tiles painted as {} rectangles",
            map.len(),
            scene.rect_count()
        );
        c.bench_function(&format!("scene/{side}x{side}"), |b| {
            b.iter(|| Scene::of(black_box(&map), 1200.0, 1200.0))
        });
    }
}

criterion_group!(benches, scenes);
criterion_main!(benches);
