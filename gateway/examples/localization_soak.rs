//! Localization soak: complete runs of the real gateway against the built-in room under the
//! original environment's physics, to measure how well the gateway knows where the robot is.
//!
//! `cargo run --release -p gateway --example localization_soak -- --runs N [--seed S] [--scale X]`
//! (`--only K` runs only the K-th of them, to look into it with `RUST_LOG`, and `--trace`
//! prints every tile's change with the tile the gateway believes the robot on and where it is;
//! `--default-room` runs the shipped default room instead, as `cargo xtask run` starts it)
//!
//! Each run picks the next of a set of scenes (empty; single boxes at most 1 unit wide, each on
//! a tile's centre; a table on a tile corner; two boxes in different rows; a wall across the
//! room with one gap; a moving obstacle) and, from `--seed`, what a browser on a busy machine
//! does to the page:
//! - a frame rate from 10–60 frames per second (jittering over a 5 fps band, frame by frame);
//! - in a third of the runs, the rate halving or doubling at a moment mid-run;
//! - the relay's delay between a command and the page: from 7 ms to 160–300 ms;
//! - in one run in eight, a stall: the page renders nothing for 2–6 s, or (a third of them)
//!   never again: a crashed page, a closed lid;
//! - in a quarter of the runs, host load on the gateway's side: two threads that spin beside
//!   it (on a 2-core machine, as busy as the machine gets);
//! - a seed for the room's randomness. Then, as a user would:
//!
//! 1. **Calibration.** `gateway::testing::calibrate::measure` drives a twin of the run's room (the same
//!    scene and frame rate, its own seed) from the start-point and measures `tile_ms`. The run's
//!    room then starts fresh, with the robot on the start tile's centre, as if it had been
//!    carried back. Should calibration fail, the run says so and takes `tile_ms` from the mean
//!    frame rate instead (`derived`).
//! 2. **The run.** `gateway::testing::serve::System::start` starts the whole gateway (robot link, app,
//!    cleaner, sensors, lamp; no web server) with its built-in room in original physics
//!    (`[room] physics = "original"`), the calibrated `[robot] tile_ms`, every other key at its
//!    default, and a fresh maps folder. Once START is possible it starts through the app, and
//!    waits, on the app's state watch, for the run to end.
//!
//! Per run it prints the scene, the conditions drawn, the outcome, whether sonar2 confirmed the
//! end, whether the learned map is correct, its false obstacles, the end error, the worst
//! distance between the published estimate and the robot standing still, the most commands any
//! one action sent, and the wall time. Last, exactly one summary line:
//! `runs N completed C confirmed K maps_correct M false_obstacles F end_error_p50 E units
//! stalls S stopped_safely T commands_per_action_max Q`, where a stalled run stopped safely
//! when it ended "the robot does not move" or completed, and Q is the most robot commands any
//! run sent for one cleaning action.
//!
//! - A map is correct when the run completed and its obstacles (`x`) are exactly the tiles whose
//!   centre the scene's static obstacles, padded, keep the robot's centre off
//!   (`room::truth::tiles_blocked_by_static_obstacles`), plus, in scenes with a moving obstacle,
//!   tiles it can block somewhere on its swing (`room::truth::tiles_a_mover_can_block`; the
//!   cleaner marks such a tile only after it was blocked twice).
//! - False obstacles are `x` tiles that are neither, counted over every run of a scene without a
//!   moving obstacle.
//! - The end error is the distance, in floor units, from the robot's true centre (the room's
//!   snapshot) when the run ended to the centre of the tile the gateway believes it is on; its
//!   median is over the completed runs.
//!
//! The room's frames are simulated, so the time scale (`--scale`, default 10) changes only how
//! precisely real-time delays (the gateway's timers, loopback TCP) land between frames. Not
//! part of CI; it stops by itself (every run is bounded by the gateway's working window, and by
//! ten minutes of real time).

use gateway::testing::calibrate::{self, Plan};
use gateway::testing::clock::Clock;
use gateway::testing::config::Config;
use gateway::testing::robot;
use gateway::testing::room::config::{
    MovingObstacleConfig, Range, RateChange, Stall, StaticObstacleConfig, Vec2, MAX_STALL_MS,
};
use gateway::testing::room::{self, truth, PhysicsModel, RoomConfig};
use gateway::testing::serve::System;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use shared::state::{EndReason, Phase, State};
use shared::{Pos, Tile};
use std::collections::BTreeSet;
use std::net::SocketAddr;
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

/// The grid the gateway divides the room into, by default: 8 × 8 tiles of 3 units.
const TILES: u16 = 8;
/// The longest a run may take in real time before it counts as stuck.
const RUN_PATIENCE: Duration = Duration::from_secs(600);
/// The width of the band the frame rate jitters in, frames per second.
const FPS_BAND: f64 = 5.0;
/// The page's frame rates drawn from, frames per second.
const FPS: (f64, f64) = (10.0, 60.0);

/// What the browser and the machine do to a run.
#[derive(Clone, Copy, Debug)]
struct Conditions {
    fps: Range,
    /// From when (simulated ms) the frame rate changes, by what factor.
    rate_change: Option<(f64, f64)>,
    /// The relay's longest delay, ms.
    relay_max_ms: f64,
    /// When the page stops rendering, for how long (ms; `None`: for ever).
    stall: Option<(f64, Option<f64>)>,
    /// Threads spinning beside the gateway.
    load: bool,
}

impl Conditions {
    fn draw(rng: &mut StdRng) -> Conditions {
        let low = rng.gen_range(FPS.0..=FPS.1 - FPS_BAND);
        let fps = Range {
            min: low,
            max: low + FPS_BAND,
        };
        let rate_change = rng.gen_bool(1.0 / 3.0).then(|| {
            let at = rng.gen_range(10_000.0..60_000.0);
            // Halve where the rate stays at 10 or more, else double.
            let factor = if low / 2.0 >= FPS.0 { 0.5 } else { 2.0 };
            (at, factor)
        });
        let relay_max_ms = rng.gen_range(160.0..=300.0);
        let stall = rng.gen_bool(1.0 / 8.0).then(|| {
            let at = rng.gen_range(5_000.0..40_000.0);
            // A third never come back (a crashed page); the others after 2–6 s.
            let lasts = (!rng.gen_bool(1.0 / 3.0)).then(|| rng.gen_range(2_000.0..6_000.0));
            (at, lasts)
        });
        let load = rng.gen_bool(0.25);
        Conditions {
            fps,
            rate_change,
            relay_max_ms,
            stall,
            load,
        }
    }

    fn describe(&self) -> String {
        let mut words = format!(
            "fps {:.1}-{:.1} relay 7-{:.0} ms",
            self.fps.min, self.fps.max, self.relay_max_ms
        );
        if let Some((at, factor)) = self.rate_change {
            words += &format!(" rate x{factor} at {:.0} s", at / 1000.0);
        }
        if let Some((at, lasts)) = self.stall {
            match lasts {
                Some(ms) => {
                    words += &format!(" stall {:.1} s at {:.0} s", ms / 1000.0, at / 1000.0)
                }
                None => words += &format!(" stall for ever at {:.0} s", at / 1000.0),
            }
        }
        if self.load {
            words += " host load";
        }
        words
    }
}

/// Spins `threads` threads until dropped: host load beside the gateway.
struct Load {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Load {
    fn spin(threads: usize) -> Load {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let threads = (0..threads)
            .map(|_| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    let mut x = 1u64;
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        x = std::hint::black_box(
                            x.wrapping_mul(6364136223846793005).wrapping_add(1),
                        );
                    }
                })
            })
            .collect();
        Load { stop, threads }
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
    }
}

/// Complete runs of the gateway against the built-in room in the original's physics.
#[derive(clap::Parser)]
struct Options {
    /// How many runs.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    runs: u32,
    /// The seed every run's scene, frame rate and room seed are drawn from.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// How much faster than real time the room runs.
    #[arg(long, default_value_t = 10.0)]
    scale: f64,
    /// Run without the gateway's pose correction, for comparison.
    #[arg(long = "no-correction", action = clap::ArgAction::SetFalse)]
    correction: bool,
    /// Run only this one of the runs, the others' draws skipped, to look into it.
    #[arg(long)]
    only: Option<usize>,
    /// Run the shipped default room (its square robot, a table and a cat) with the default
    /// configuration at `--scale`, as a new user starts it, and count the runs that complete.
    #[arg(long)]
    default_room: bool,
    /// Print every change of a tile as it happens, with the tile the gateway believes the
    /// robot on and where the room has it: how a wrong map came about.
    #[arg(long)]
    trace: bool,
}

fn options() -> anyhow::Result<Options> {
    let o = <Options as clap::Parser>::parse();
    if !(o.scale.is_finite() && o.scale > 0.0) {
        anyhow::bail!("--scale must be above 0");
    }
    Ok(o)
}

/// A room to clean.
struct Scene {
    name: &'static str,
    room: RoomConfig,
}

/// A box's centre and size, in floor units.
type Placed = ((f64, f64), (f64, f64));

/// The shipped room's floor, start and sonars with nothing on it but `statics` and `movers`.
fn scene(
    name: &'static str,
    statics: &[Placed],
    movers: Vec<MovingObstacleConfig>,
) -> anyhow::Result<Scene> {
    let mut room = RoomConfig::default_room()?;
    let floor = room.floor.size;
    room.static_obstacles = statics
        .iter()
        .enumerate()
        .map(|(i, &((x, y), (w, d)))| StaticObstacleConfig {
            name: format!("{name}-{i}"),
            center_position: Vec2 {
                x: x / floor.x,
                y: y / floor.y,
            },
            size: Vec2 {
                x: w / floor.x,
                y: d / floor.y,
            },
        })
        .collect();
    room.moving_obstacles = movers;
    room.validate()?;
    Ok(Scene { name, room })
}

/// Column 0 (sonar1's) and row 7 (sonar2's) stay free, and so does every tile's centre but
/// those the scene means to block.
fn scenes() -> anyhow::Result<Vec<Scene>> {
    let cat = MovingObstacleConfig {
        name: "cat".into(),
        // Swings along row 4's centre line, 4.5 units either side of column 4's centre; 1.5
        // units wide, it collides within 2.25 units. So it can block row 4 from column 2 to 6
        // and never comes within 0.75 units of a centre of rows 3 and 5, or within 2.25 of
        // columns 1 and 7: the tiles it can block are clear-cut, and rows 0 to 7 stay joined
        // through columns 0, 1 and 7.
        position: Vec2 {
            x: 13.5 / 24.0,
            y: 13.5 / 24.0,
        },
        direction_axis: room::config::AxisFlags { x: true, y: false },
        speed: 0.5,
        range: 4.5,
        size: Some(Vec2 {
            x: 1.5 / 24.0,
            y: 1.5 / 24.0,
        }),
    };
    Ok(vec![
        scene("empty", &[], vec![])?,
        scene("box-1x1", &[((10.5, 7.5), (1.0, 1.0))], vec![])?,
        scene("box-0.8x0.8", &[((16.5, 13.5), (0.8, 0.8))], vec![])?,
        scene("box-1x0.5", &[((7.5, 16.5), (1.0, 0.5))], vec![])?,
        scene("table", &[((12.0, 12.0), (3.0, 2.0))], vec![])?,
        scene(
            "two-boxes",
            &[((10.5, 7.5), (1.0, 1.0)), ((16.5, 16.5), (1.0, 0.5))],
            vec![],
        )?,
        // Across row 4 (centre 13.5) but for column 5 (centre 16.5), which the padded ends of
        // the two halves leave 0.5 units clear of on either side.
        scene(
            "wall-gap",
            &[((7.0, 13.5), (14.0, 0.5)), ((21.5, 13.5), (5.0, 0.5))],
            vec![],
        )?,
        scene("cat", &[], vec![cat])?,
    ])
}

/// What one run found.
struct Finding {
    scene: &'static str,
    conditions: Conditions,
    tile_ms: u64,
    calibrated: bool,
    outcome: String,
    completed: bool,
    confirmed: bool,
    map_correct: bool,
    has_movers: bool,
    false_obstacles: usize,
    /// Ended "the robot does not move".
    not_moving: bool,
    /// The most commands one action sent.
    commands_per_action: u64,
    end_error: f64,
    /// The largest distance between the estimate and the robot standing still, in units.
    worst_error: f64,
    wall: Duration,
}

/// The room of one run: the scene under the original physics in `conditions`, seeded.
fn physical(scene: &Scene, conditions: &Conditions, seed: u64) -> RoomConfig {
    let mut room = scene.room.clone();
    room.physics.model = PhysicsModel::Original;
    room.physics.fps = conditions.fps;
    room.physics.first_frame_ms = Range {
        min: 7.0,
        max: conditions.relay_max_ms,
    };
    room.physics.rate_change = conditions
        .rate_change
        .map(|(at_ms, factor)| RateChange { at_ms, factor });
    room.physics.stall = conditions.stall.map(|(at_ms, lasts)| Stall {
        at_ms,
        for_ms: lasts.unwrap_or(MAX_STALL_MS),
    });
    room.physics.seed = seed;
    room
}

/// The room calibration measures in: the run's page as it is at the start, before any
/// change of rate or stall.
fn as_at_start(conditions: &Conditions) -> Conditions {
    Conditions {
        rate_change: None,
        stall: None,
        ..*conditions
    }
}

/// `tile_ms` measured by `ddr calibrate`'s procedure against a twin of the run's room.
async fn calibrate_against(room: RoomConfig, config: &Config) -> anyhow::Result<u64> {
    let twin = room::spawn(
        room,
        SocketAddr::from(([127, 0, 0, 1], 0)),
        config.time_scale,
    )
    .await?;
    let clock = Clock::scaled(config.time_scale)?;
    let end = CancellationToken::new();
    let mut link = robot::spawn(
        config.robot.clone(),
        (TILES, TILES),
        twin.local_addr().to_string(),
        None,
        clock,
        end.clone(),
    );
    let plan = Plan::for_room(u32::from(TILES), 24.0);
    let measured = calibrate::measure(&mut link, clock, &config.robot, plan).await;
    end.cancel();
    twin.shutdown().await;
    Ok(measured?.tile_ms)
}

/// The defaults, on free loopback ports, in scaled time, saving maps in `dir`.
/// The configuration a user writes for the original environment: its point robot stops at the
/// wall and two units from a box, and its first frame comes 7–160 ms after a command. Those
/// delays are the room's simulated time, while `latency_ms` is real time: divided by the scale.
/// `--no-correction` keeps all of it but the pose estimate.
fn base_config(dir: &std::path::Path, scale: f64, correction: bool) -> Config {
    let mut config = Config {
        time_scale: scale,
        maps_dir: dir.to_path_buf(),
        ..Config::default()
    };
    config.mqtt.embedded_listen = SocketAddr::from(([127, 0, 0, 1], 0));
    config.mqtt.credentials_file = dir.join("mqtt-credentials.toml");
    config.room.physics = Some(PhysicsModel::Original);
    let robot = &mut config.robot;
    robot.pose_correction = correction;
    robot.wall_clearance = 0.0;
    robot.obstacle_clearance = 2.0;
    robot.latency_ms = (85.0 / scale).round() as u64;
    robot.latency_jitter_ms = (45.0 / scale).round() as u64;
    // A command reaches the page up to 160 ms after it is sent, each delay drawn anew: wait
    // that long after a move before the next command, or the next one may overtake its end.
    robot.settle_ms = 160;
    config
}

/// Waits on the app's state watch until `done` holds, and returns that state.
async fn wait_for(system: &System, done: impl Fn(&State) -> bool) -> anyhow::Result<State> {
    let mut watch = system.app.watch();
    loop {
        {
            let published = watch.borrow_and_update();
            if done(&published.state) {
                return Ok(published.state.clone());
            }
        }
        watch.changed().await?;
    }
}

/// Prints the tiles that changed since `before`, with the tile the gateway believes the robot
/// on and the room's own tile and position for it.
fn trace_tiles(before: &shared::TileMap, state: &State, room: Option<&room::RoomHandle>) {
    let truth = room.map(|r| r.snapshot().robot.position);
    for (pos, tile) in state.map.iter() {
        if before.get(pos) == Some(tile) {
            continue;
        }
        let (tx, ty) = truth.map_or((f64::NAN, f64::NAN), |p| (p.x, p.y));
        let side = 24.0 / f64::from(TILES);
        eprintln!(
            "tile ({},{}) {:?} -> {:?}: believed on ({},{}), truly on ({},{}) at ({tx:.2}, {ty:.2})",
            pos.x,
            pos.y,
            before.get(pos),
            tile,
            state.pose.pos.x,
            state.pose.pos.y,
            (tx / side).floor(),
            (ty / side).floor(),
        );
    }
}

fn tile_center(pos: Pos) -> (f64, f64) {
    let tile = 24.0 / f64::from(TILES);
    (
        (f64::from(pos.x) + 0.5) * tile,
        (f64::from(pos.y) + 0.5) * tile,
    )
}

async fn one_run(
    scene: &Scene,
    conditions: Conditions,
    seed: u64,
    scale: f64,
    correction: bool,
    trace: bool,
) -> anyhow::Result<Finding> {
    let began = Instant::now();
    let dir = tempfile::tempdir()?;
    let room = physical(scene, &conditions, seed);
    let mut config = base_config(dir.path(), scale, correction);
    // The relay's delay as this run's page has it: its middle and its spread, in real time.
    config.robot.latency_ms = ((7.0 + conditions.relay_max_ms) / 2.0 / scale).round() as u64;
    config.robot.latency_jitter_ms = ((conditions.relay_max_ms - 7.0) / 3.5 / scale).round() as u64;
    config.robot.settle_ms = conditions.relay_max_ms.ceil() as u64;
    let fps = conditions.fps;
    let twin = physical(scene, &as_at_start(&conditions), seed ^ 0x5eed);
    let (tile_ms, calibrated) = match calibrate_against(twin, &config).await {
        Ok(tile_ms) => (tile_ms, true),
        Err(error) => {
            eprintln!("calibration failed ({error}); tile_ms from the mean frame rate");
            let speed_per_ms = room.player.speed * (fps.min + fps.max) / 2.0 / 1000.0;
            (
                (24.0 / f64::from(TILES) / speed_per_ms).round() as u64,
                false,
            )
        }
    };
    config.robot.tile_ms = tile_ms;
    let room_file = dir.path().join("room.json");
    std::fs::write(&room_file, serde_json::to_string_pretty(&room)?)?;
    config.room.config = Some(room_file);

    let system = System::start(config).await?;
    let mut worst = 0.0_f64;
    // The most commands one action sent: each action's cost arrives as its own change of the
    // run's command count.
    let (mut updates, _) = system.app.subscribe();
    let most_per_action = tokio::spawn(async move {
        let (mut last, mut most) = (0u64, 0u64);
        loop {
            match updates.recv().await {
                Ok(stamped) => {
                    if let shared::state::Update::Run { run } = &stamped.update {
                        if run.commands < last {
                            last = 0;
                        }
                        most = most.max(run.commands - last);
                        last = run.commands;
                    }
                }
                Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => continue,
                Err(tokio::sync::broadcast::error::RecvError::Closed) => return most,
            }
        }
    });
    let _load = conditions.load.then(|| Load::spin(2));
    let ended = tokio::time::timeout(RUN_PATIENCE, async {
        wait_for(&system, |s| s.conditions.refusals(&s.settings).is_empty()).await?;
        system.app.start("soak").await?;
        // Until the run ends, every estimate published while the robot stands still is set
        // against where the room has it.
        let mut watch = system.app.watch();
        let mut last = None;
        let mut map_before = watch.borrow().state.map.clone();
        loop {
            let (phase, estimate) = {
                let published = watch.borrow_and_update();
                if trace {
                    trace_tiles(&map_before, &published.state, system.room.as_ref());
                    map_before = published.state.map.clone();
                }
                (published.state.run.phase, published.state.estimate)
            };
            if phase == Phase::Ended {
                return anyhow::Ok(watch.borrow().state.clone());
            }
            // Only a new estimate: an old one stays published while the robot moves on.
            let fresh = estimate.filter(|_| estimate != last);
            last = estimate;
            if let (Some(e), Some(room)) = (fresh, system.room.as_ref()) {
                let robot = room.snapshot().robot;
                if robot.activity == room::snapshot::Activity::Idle {
                    let error = (robot.position.x - e.x).hypot(robot.position.y - e.y);
                    worst = worst.max(error);
                }
            }
            watch.changed().await?;
        }
    })
    .await;
    let truth_position = system
        .room
        .as_ref()
        .map(|r| r.snapshot().robot.position)
        .ok_or_else(|| anyhow::anyhow!("the built-in room is not running"))?;
    let state = match ended {
        Ok(state) => state?,
        Err(_) => {
            let _ = system.app.stop("soak").await;
            wait_for(&system, |s| s.run.phase == Phase::Ended).await?
        }
    };
    drop(_load);
    system.shutdown().await;
    let commands_per_action = most_per_action.await.unwrap_or(u64::MAX);

    let (outcome, completed, confirmed) = match &state.run.reason {
        Some(EndReason::Completed) => ("completed".to_owned(), true, true),
        Some(EndReason::NotConfirmed) => ("end not confirmed".to_owned(), true, false),
        Some(other) => (other.to_string(), false, false),
        None => ("no reason".to_owned(), false, false),
    };
    let learned: BTreeSet<Pos> = state
        .map
        .iter()
        .filter(|&(_, tile)| tile == Tile::Obstacle)
        .map(|(pos, _)| pos)
        .collect();
    let fixed: BTreeSet<Pos> = truth::tiles_blocked_by_static_obstacles(&scene.room, TILES, TILES)
        .into_iter()
        .collect();
    let mover: BTreeSet<Pos> = truth::tiles_a_mover_can_block(&scene.room, TILES, TILES)
        .into_iter()
        .collect();
    let has_movers = !scene.room.moving_obstacles.is_empty();
    let unexplained = learned
        .iter()
        .filter(|p| !fixed.contains(p) && !mover.contains(p))
        .count();
    let map_correct = completed && fixed.is_subset(&learned) && unexplained == 0;
    if !map_correct {
        let show = |set: &BTreeSet<Pos>| {
            set.iter()
                .map(|p| format!("({},{})", p.x, p.y))
                .collect::<Vec<_>>()
                .join(" ")
        };
        eprintln!(
            "{}: learned x {} | fixed {} | a mover can block {}",
            scene.name,
            show(&learned),
            show(&fixed),
            show(&mover)
        );
    }
    let (cx, cy) = tile_center(state.pose.pos);
    Ok(Finding {
        scene: scene.name,
        conditions,
        not_moving: state.run.reason == Some(EndReason::RobotNotMoving),
        commands_per_action,
        tile_ms,
        calibrated,
        outcome,
        completed,
        confirmed,
        map_correct,
        has_movers,
        false_obstacles: if has_movers { 0 } else { unexplained },
        end_error: (truth_position.x - cx).hypot(truth_position.y - cy),
        worst_error: worst,
        wall: began.elapsed(),
    })
}

/// One run of the shipped default room with the defaults at `scale`: its end, in words, and
/// whether it completed.
async fn default_room_run(scale: f64) -> anyhow::Result<(String, bool)> {
    let dir = tempfile::tempdir()?;
    let mut config = Config {
        time_scale: scale,
        maps_dir: dir.path().to_path_buf(),
        ..Config::default()
    };
    config.mqtt.embedded_listen = SocketAddr::from(([127, 0, 0, 1], 0));
    config.mqtt.credentials_file = dir.path().join("mqtt-credentials.toml");
    let system = System::start(config).await?;
    let ended = tokio::time::timeout(RUN_PATIENCE, async {
        wait_for(&system, |s| s.conditions.refusals(&s.settings).is_empty()).await?;
        system.app.start("soak").await?;
        wait_for(&system, |s| s.run.phase == Phase::Ended).await
    })
    .await;
    system.shutdown().await;
    let state = ended.map_err(|_| anyhow::anyhow!("a run did not end in {RUN_PATIENCE:?}"))??;
    let reason = state.run.reason;
    Ok((
        reason
            .as_ref()
            .map_or("no reason".into(), |r| r.to_string()),
        reason == Some(EndReason::Completed),
    ))
}

fn default_room(options: &Options) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Runtime::new()?;
    let mut completed = 0;
    for run in 0..options.runs {
        let began = Instant::now();
        let (outcome, done) = runtime.block_on(default_room_run(options.scale))?;
        completed += usize::from(done);
        println!(
            "run {run} default room at scale {} outcome {outcome} wall {:.1} s",
            options.scale,
            began.elapsed().as_secs_f64()
        );
    }
    println!(
        "default room runs {} completed {completed} at scale {}",
        options.runs, options.scale
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let options = options()?;
    if let Ok(filter) = tracing_subscriber::EnvFilter::try_from_default_env() {
        tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_writer(std::io::stderr)
            .init();
    }
    if options.default_room {
        return default_room(&options);
    }
    let scenes = scenes()?;
    let mut rng = StdRng::seed_from_u64(options.seed);
    let runtime = tokio::runtime::Runtime::new()?;
    let mut findings = Vec::new();
    for run in 0..options.runs as usize {
        let scene = &scenes[run % scenes.len()];
        let conditions = Conditions::draw(&mut rng);
        let seed = rng.gen();
        if options.only.is_some_and(|only| only != run) {
            continue;
        }
        let finding = runtime.block_on(one_run(
            scene,
            conditions,
            seed,
            options.scale,
            options.correction,
            options.trace,
        ))?;
        println!(
            "run {run} scene {} {} tile_ms {} ({}) outcome {} confirmed {} map {} \
             false_obstacles {} end_error {:.2} units worst_estimate_error {:.2} \
             commands_per_action {} wall {:.1} s",
            finding.scene,
            finding.conditions.describe(),
            finding.tile_ms,
            if finding.calibrated {
                "calibrated"
            } else {
                "derived"
            },
            finding.outcome,
            if finding.confirmed { "yes" } else { "no" },
            if finding.map_correct {
                "correct"
            } else {
                "wrong"
            },
            if finding.has_movers {
                "-".to_owned()
            } else {
                finding.false_obstacles.to_string()
            },
            finding.end_error,
            finding.worst_error,
            finding.commands_per_action,
            finding.wall.as_secs_f64(),
        );
        findings.push(finding);
    }
    let completed = findings.iter().filter(|f| f.completed).count();
    let stalled: Vec<&Finding> = findings
        .iter()
        .filter(|f| f.conditions.stall.is_some())
        .collect();
    let stopped_safely = stalled
        .iter()
        .filter(|f| f.not_moving || f.completed)
        .count();
    let most_per_action = findings
        .iter()
        .map(|f| f.commands_per_action)
        .max()
        .unwrap_or(0);
    let confirmed = findings.iter().filter(|f| f.confirmed).count();
    let correct = findings.iter().filter(|f| f.map_correct).count();
    let false_obstacles: usize = findings.iter().map(|f| f.false_obstacles).sum();
    let mut errors: Vec<f64> = findings
        .iter()
        .filter(|f| f.completed)
        .map(|f| f.end_error)
        .collect();
    errors.sort_by(f64::total_cmp);
    let median = match errors.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => errors[n / 2],
        n => (errors[n / 2 - 1] + errors[n / 2]) / 2.0,
    };
    let wall: f64 = findings.iter().map(|f| f.wall.as_secs_f64()).sum::<f64>();
    println!(
        "wall time per run: {:.1} s on average at scale {}",
        wall / findings.len() as f64,
        options.scale
    );
    println!(
        "runs {} completed {completed} confirmed {confirmed} maps_correct {correct} \
         false_obstacles {false_obstacles} end_error_p50 {median:.2} units stalls {} \
         stopped_safely {stopped_safely} commands_per_action_max {most_per_action}",
        findings.len(),
        stalled.len(),
    );
    Ok(())
}
