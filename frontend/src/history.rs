//! The History tab's rules: the runs as they page in and which small map to fetch next, a
//! run's replay (the step shown, playing or not, how fast), and the words for a run's facts.
//! Pure, so it is tested natively; the markup is in `view::history` and `view::replay`.

use shared::api::{RunDetail, RunSummary, RunsPage};
use shared::{Heading, Pos, Pose, TileMap};
use std::rc::Rc;

/// How many runs one page of the list asks for. Each listed run costs one request for its
/// small map, so this also bounds those.
pub const PAGE: u32 = 10;

/// What a fleet's History list is narrowed to: one robot's runs, runs that ended one way.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RunFilter {
    pub robot: Option<String>,
    pub outcome: Option<String>,
}

/// The ends a run may have, as a fleet's filter offers them (the kinds of the state's end
/// reasons, and `interrupted`).
pub const OUTCOMES: &[&str] = &[
    "completed",
    "stopped",
    "too_hot",
    "out_of_hours",
    "sensor_lost",
    "end_unreachable",
    "robot_link_lost",
    "robot_not_moving",
    "not_confirmed",
    "shutdown",
    "interrupted",
];

impl RunFilter {
    /// What it adds to a page's query (`&robot=…&outcome=…`). Names go only as the fleet
    /// spells them (letters, digits, `_` and `-`), so nothing needs escaping; anything else
    /// is left out.
    pub fn query(&self) -> String {
        let plain = |v: &str| {
            !v.is_empty()
                && v.bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
        };
        let mut query = String::new();
        for (key, value) in [("robot", &self.robot), ("outcome", &self.outcome)] {
            if let Some(value) = value.as_deref().filter(|v| plain(v)) {
                query.push_str(&format!("&{key}={value}"));
            }
        }
        query
    }
}

/// The runs listed so far, newest first, with the maps fetched for their pictures.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Runs {
    /// What the list is narrowed to (on a fleet).
    pub filter: RunFilter,
    pub runs: Vec<RunSummary>,
    /// The `before` of the next (older) page; `None` on the last page.
    pub next_before: Option<i64>,
    /// A page has been asked for and has not arrived.
    pub loading: bool,
    /// Why the last page could not be read.
    pub error: Option<String>,
    /// Each run's learned map once fetched (`None` when it has none), by run id. A list, as
    /// it holds only the runs listed.
    maps: Vec<(i64, Option<Rc<TileMap>>)>,
    /// The run whose map is on its way: one at a time, so a page's maps come one by one.
    fetching: Option<i64>,
}

impl Runs {
    /// Asks for the first page again (the tab was opened). Maps already fetched stay, since a
    /// run's map never changes once it is written; a run that had none may have one now.
    pub fn reload(&mut self) {
        self.runs.clear();
        self.next_before = None;
        self.loading = true;
        self.error = None;
        self.maps.retain(|(_, map)| map.is_some());
    }

    /// Narrows the list to `filter`; whether that changed it (then it is listed afresh, and
    /// its first page is to be asked for).
    pub fn filter_by(&mut self, filter: RunFilter) -> bool {
        if filter == self.filter {
            return false;
        }
        self.filter = filter;
        self.reload();
        true
    }

    /// Asks for the next page; `None` when there is none or one is on its way.
    pub fn more(&mut self) -> Option<i64> {
        let before = self.next_before.filter(|_| !self.loading)?;
        self.loading = true;
        self.error = None;
        Some(before)
    }

    /// A page arrived: its runs go after those listed (any listed already are skipped).
    pub fn arrived(&mut self, page: RunsPage) {
        self.loading = false;
        self.next_before = page.next_before;
        for run in page.runs {
            if !self.runs.iter().any(|r| r.id == run.id) {
                self.runs.push(run);
            }
        }
    }

    pub fn failed(&mut self, why: String) {
        self.loading = false;
        self.error = Some(why);
    }

    /// The next listed run whose map to fetch, now marked as on its way; `None` while one is.
    pub fn next_map(&mut self) -> Option<i64> {
        if self.fetching.is_some() {
            return None;
        }
        let id = self
            .runs
            .iter()
            .map(|r| r.id)
            .find(|id| !self.maps.iter().any(|(known, _)| known == id))?;
        self.fetching = Some(id);
        Some(id)
    }

    /// A run's map arrived (`None`: it has none, or it could not be read; it is not asked
    /// for again until the tab is opened again).
    pub fn map_arrived(&mut self, id: i64, map: Option<TileMap>) {
        if self.fetching == Some(id) {
            self.fetching = None;
        }
        self.maps.retain(|(known, _)| *known != id);
        self.maps.push((id, map.map(Rc::new)));
    }

    /// The map fetched for a run's picture, if any.
    pub fn map(&self, id: i64) -> Option<&Rc<TileMap>> {
        self.maps
            .iter()
            .find(|(known, _)| *known == id)
            .and_then(|(_, map)| map.as_ref())
    }
}

/// A run opened for its replay: its facts, the map to draw under the path, and the path.
#[derive(Clone, Debug, PartialEq)]
pub struct Shown {
    pub run: RunSummary,
    pub map: Rc<TileMap>,
    /// Whether `map` is the run's learned map; if not, it is a blank one the path fits on
    /// (the run had not ended when it was recorded).
    pub learned: bool,
    pub path: Rc<Vec<Pose>>,
}

impl Shown {
    /// `None` for a path that fits on no map (it never does from this gateway).
    pub fn of(detail: RunDetail) -> Option<Shown> {
        let (map, learned) = match detail.map {
            Some(map) => (map, true),
            None => (blank_for(&detail.path)?, false),
        };
        Some(Shown {
            run: detail.summary,
            map: Rc::new(map),
            learned,
            path: Rc::new(detail.path),
        })
    }
}

/// The smallest blank map the whole path fits on, at least 1×1.
fn blank_for(path: &[Pose]) -> Option<TileMap> {
    let across = path.iter().map(|p| usize::from(p.pos.x) + 1).max();
    let down = path.iter().map(|p| usize::from(p.pos.y) + 1).max();
    TileMap::new(across.unwrap_or(1), down.unwrap_or(1)).ok()
}

/// The play speeds on offer: how many times faster than [`STEPS_PER_SECOND`].
pub const SPEEDS: [u32; 3] = [1, 4, 16];

/// The replay's pace at 1×: slow enough to follow each turn by eye.
pub const STEPS_PER_SECOND: f64 = 2.0;

/// Where a replay is: the step shown (an index into the path), whether it plays, how fast.
#[derive(Clone, Debug, PartialEq)]
pub struct Replay {
    pub step: usize,
    /// The last step there is: the path's length less one (0 for an empty path).
    pub last: usize,
    pub playing: bool,
    pub speed: u32,
    /// The part of a step played but not yet shown, so slow frames add up.
    carry: f64,
}

impl Replay {
    /// At the start of a path of `steps` poses, paused, at 1×.
    pub fn new(steps: usize) -> Replay {
        Replay {
            step: 0,
            last: steps.saturating_sub(1),
            playing: false,
            speed: SPEEDS[0],
            carry: 0.0,
        }
    }

    /// Shows `step` (the last one if past it); playing goes on from there.
    pub fn seek(&mut self, step: usize) {
        self.step = step.min(self.last);
        self.carry = 0.0;
    }

    /// Plays or pauses; playing at the last step starts again from the first.
    pub fn play_pause(&mut self) {
        self.playing = !self.playing;
        if self.playing && self.step >= self.last {
            self.seek(0);
        }
    }

    pub fn set_speed(&mut self, speed: u32) {
        self.speed = speed.max(1);
    }

    /// `ms` of the browser's time went by: moves on as many steps as that makes at the speed,
    /// stopping at the last. Whether the step changed.
    pub fn advance(&mut self, ms: f64) -> bool {
        if !self.playing {
            return false;
        }
        self.carry += ms.max(0.0) / 1000.0 * STEPS_PER_SECOND * f64::from(self.speed);
        let whole = self.carry.floor();
        self.carry -= whole;
        let before = self.step;
        self.step = self.step.saturating_add(whole as usize).min(self.last);
        if self.step >= self.last {
            self.playing = false;
            self.carry = 0.0;
        }
        self.step != before
    }
}

/// The robot's pose at `step` of `path` (the last pose past its end); `None` for no path.
pub fn pose_at(path: &[Pose], step: usize) -> Option<Pose> {
    path.get(step).or(path.last()).copied()
}

/// The tiles the robot went over up to `step`, each once per visit: turning on the spot adds
/// a pose but no tile, so the line drawn through them has no zero-length pieces.
pub fn trail(path: &[Pose], step: usize) -> Vec<Pos> {
    let mut tiles: Vec<Pos> = Vec::new();
    for pose in path.iter().take(step.saturating_add(1)) {
        if tiles.last() != Some(&pose.pos) {
            tiles.push(pose.pos);
        }
    }
    tiles
}

/// A heading in words, for the replay's caption.
pub fn heading_words(heading: Heading) -> &'static str {
    match heading {
        Heading::North => "north",
        Heading::East => "east",
        Heading::South => "south",
        Heading::West => "west",
    }
}

/// How long a run took, in words: `37 s`, `4 min 05 s`, `1 h 02 min`; a dash while it goes.
pub fn duration(ms: Option<u64>) -> String {
    let Some(ms) = ms else {
        return "—".into();
    };
    let s = ms / 1000;
    let (h, m, s) = (s / 3600, (s / 60) % 60, s % 60);
    if h > 0 {
        format!("{h} h {m:02} min")
    } else if m > 0 {
        format!("{m} min {s:02} s")
    } else {
        format!("{s} s")
    }
}

/// How a run ended, in words: its reason, else its outcome's kind; `going` while it goes.
pub fn outcome(run: &RunSummary) -> String {
    match (&run.reason, &run.outcome) {
        (Some(reason), _) if !reason.is_empty() => reason.clone(),
        (_, Some(kind)) => kind.replace('_', " "),
        (_, None) => "going".into(),
    }
}

/// The CSS class of a run's outcome: good news, bad news, or still going.
pub fn outcome_class(run: &RunSummary) -> &'static str {
    match run.outcome.as_deref() {
        Some("completed") => "good",
        Some(_) => "bad",
        None => "going",
    }
}

/// `cleaned of reachable tiles`.
pub fn tiles(run: &RunSummary) -> String {
    format!("{} of {} tiles", run.tiles_cleaned, run.tiles_reachable)
}

/// A date and time of day as `YYYY-MM-DD HH:MM`, from the calendar fields (month from 1).
pub fn date_time(year: u32, month: u32, day: u32, hour: u32, minute: u32) -> String {
    format!("{year:04}-{month:02}-{day:02} {hour:02}:{minute:02}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fleets_filter_lists_afresh_and_asks_only_for_plain_names() {
        let mut runs = Runs::default();
        runs.arrived(RunsPage {
            runs: vec![run(2), run(1)],
            next_before: None,
        });
        assert!(!runs.filter_by(RunFilter::default()), "the same filter");
        assert_eq!(runs.runs.len(), 2);
        let kitchen = RunFilter {
            robot: Some("kitchen".into()),
            outcome: Some("too_hot".into()),
        };
        assert!(runs.filter_by(kitchen.clone()));
        assert!(runs.runs.is_empty() && runs.loading);
        assert_eq!(kitchen.query(), "&robot=kitchen&outcome=too_hot");
        let odd = RunFilter {
            robot: Some("a&b=c".into()),
            outcome: None,
        };
        assert_eq!(odd.query(), "");
        assert!(OUTCOMES.contains(&"interrupted"));
    }

    fn run(id: i64) -> RunSummary {
        RunSummary {
            id,
            robot: None,
            started_by: "olga".into(),
            started_at: "2026-12-15T16:00:00+01:00".into(),
            ended_at: Some("2026-12-15T16:04:05+01:00".into()),
            outcome: Some("stopped".into()),
            reason: Some("stopped by olga".into()),
            actions: 40,
            bumps: 1,
            tiles_cleaned: 12,
            tiles_reachable: 60,
            duration_ms: Some(245_000),
        }
    }

    fn page(ids: &[i64], next_before: Option<i64>) -> RunsPage {
        RunsPage {
            runs: ids.iter().map(|&id| run(id)).collect(),
            next_before,
        }
    }

    #[test]
    fn the_list_pages_with_before_and_fetches_one_map_at_a_time() {
        let mut runs = Runs::default();
        runs.reload();
        assert!(runs.loading);
        assert_eq!(runs.more(), None, "no next page before the first arrives");
        runs.arrived(page(&[30, 29], Some(29)));
        assert_eq!(runs.next_map(), Some(30));
        assert_eq!(runs.next_map(), None, "one map at a time");
        runs.map_arrived(30, TileMap::new(8, 8).ok());
        assert_eq!(runs.next_map(), Some(29));
        runs.map_arrived(29, None);
        assert_eq!(runs.next_map(), None, "every listed run asked once");
        assert!(runs.map(30).is_some() && runs.map(29).is_none());

        assert_eq!(runs.more(), Some(29));
        assert_eq!(runs.more(), None, "one page at a time");
        runs.arrived(page(&[29, 28], None));
        let ids: Vec<i64> = runs.runs.iter().map(|r| r.id).collect();
        assert_eq!(ids, [30, 29, 28], "newest first, none twice");
        assert_eq!(runs.more(), None, "the last page");

        // Opened again: the first page anew; a map fetched stays, a missing one is asked again.
        runs.reload();
        assert!(runs.runs.is_empty());
        runs.arrived(page(&[31, 30, 29], Some(29)));
        assert_eq!(runs.next_map(), Some(31));
        runs.map_arrived(31, None);
        assert_eq!(runs.next_map(), Some(29));
        runs.failed("The gateway cannot be reached.".into());
        assert!(!runs.loading && runs.error.is_some());
    }

    #[test]
    fn the_replay_steps_at_its_speed_and_stops_at_the_end() {
        let mut replay = Replay::new(40);
        assert_eq!((replay.step, replay.last, replay.playing), (0, 39, false));
        assert!(!replay.advance(1000.0), "paused: nothing moves");
        replay.play_pause();
        // 2 steps a second at 1×: a quarter second is half a step, two of them one step.
        assert!(!replay.advance(250.0));
        assert!(replay.advance(250.0));
        assert_eq!(replay.step, 1);
        replay.set_speed(16);
        assert!(replay.advance(500.0));
        assert_eq!(replay.step, 17);
        replay.seek(5);
        assert_eq!(replay.step, 5);
        assert!(replay.playing, "seeking while playing plays on");
        assert!(replay.advance(10_000.0));
        assert_eq!(replay.step, 39);
        assert!(!replay.playing, "it stops at the last step");
        replay.play_pause();
        assert_eq!((replay.step, replay.playing), (0, true), "and starts over");
        replay.seek(1000);
        assert_eq!(replay.step, 39);
        let empty = Replay::new(0);
        assert_eq!((empty.step, empty.last), (0, 0));
    }

    #[test]
    fn the_pose_and_the_trail_at_a_step() {
        let path = [
            Pose::new(0, 0, Heading::East),
            Pose::new(1, 0, Heading::East),
            Pose::new(1, 0, Heading::South),
            Pose::new(1, 1, Heading::South),
        ];
        assert_eq!(pose_at(&path, 2), Some(Pose::new(1, 0, Heading::South)));
        assert_eq!(pose_at(&path, 99), Some(Pose::new(1, 1, Heading::South)));
        assert_eq!(pose_at(&[], 0), None);
        assert_eq!(trail(&path, 0), [Pos::new(0, 0)]);
        assert_eq!(trail(&path, 2), [Pos::new(0, 0), Pos::new(1, 0)]);
        assert_eq!(trail(&path, 3).len(), 3);
        assert_eq!(heading_words(Heading::South), "south");
    }

    #[test]
    fn a_run_without_a_map_is_drawn_on_a_blank_one_its_path_fits() {
        let detail = RunDetail {
            summary: run(3),
            map: None,
            path: vec![
                Pose::new(0, 0, Heading::East),
                Pose::new(4, 2, Heading::East),
            ],
        };
        let shown = Shown::of(detail.clone()).expect("a map");
        assert!(!shown.learned);
        assert_eq!((shown.map.width(), shown.map.height()), (5, 3));
        let learned = Shown::of(RunDetail {
            map: TileMap::new(8, 8).ok(),
            ..detail.clone()
        })
        .expect("a map");
        assert!(learned.learned && learned.map.width() == 8);
        let nothing = Shown::of(RunDetail {
            path: Vec::new(),
            ..detail
        })
        .expect("a map");
        assert_eq!((nothing.map.width(), nothing.map.height()), (1, 1));
    }

    #[test]
    fn facts_in_words() {
        assert_eq!(duration(Some(37_400)), "37 s");
        assert_eq!(duration(Some(245_000)), "4 min 05 s");
        assert_eq!(duration(Some(3_720_000)), "1 h 02 min");
        assert_eq!(duration(None), "—");
        let mut r = run(1);
        assert_eq!(outcome(&r), "stopped by olga");
        assert_eq!(outcome_class(&r), "bad");
        r.reason = None;
        r.outcome = Some("end_unreachable".into());
        assert_eq!(outcome(&r), "end unreachable");
        r.outcome = Some("completed".into());
        assert_eq!(outcome_class(&r), "good");
        r.outcome = None;
        assert_eq!(
            (outcome(&r).as_str(), outcome_class(&r)),
            ("going", "going")
        );
        assert_eq!(tiles(&r), "12 of 60 tiles");
        assert_eq!(date_time(2026, 3, 7, 9, 5), "2026-03-07 09:05");
    }
}
