//! Driving the robot through a calibration over its link: down the start column and back,
//! then off the wall, reading sonar1 after every move.

use super::fit::{fit, unsteadiness, wall_stop, Clearance, Sample, Unsteady, CLEARANCE_STEPS};
use super::CalibrateError;
use crate::clock::Clock;
use crate::robot::{RobotConfig, RobotLink};
use crate::supervisor::{RobotEvent, RobotRequest, Sonar};
use shared::{Action, Heading, Pos, Pose};
use std::time::Duration;
use tracing::{info, warn};

/// What a calibration measured.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// The readings the fit went through.
    pub samples: Vec<Sample>,
    /// Floor units per millisecond of forward move.
    pub speed: f64,
    /// Root mean square distance of the readings from the fitted line, in floor units.
    pub(crate) residual: f64,
    /// The side of one tile, in floor units.
    pub(crate) tile_size: f64,
    /// How long one tile forward takes at that speed.
    pub tile_ms: u64,
    /// What sonar1 reported once the robot was back, if it saw it.
    pub back_at: Option<i64>,
    /// How far from the top wall the robot's centre stops when the wall stops it, if sonar1's
    /// readings could tell.
    pub wall_clearance: Option<Clearance>,
    /// Set when the speed changed while measuring: the page's frame rate was too unsteady for
    /// `tile_ms` to be trusted.
    pub(crate) unsteady: Option<Unsteady>,
}

/// How to drive the robot while measuring.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plan {
    /// The most forward moves to make (one tile each at the assumed speed).
    pub(crate) steps: u32,
    /// The side of one tile, in floor units.
    pub(crate) tile_size: f64,
}

impl Plan {
    /// Drives the whole column of a room `tiles` tiles long, `floor_size` units deep.
    pub fn for_room(tiles: u32, floor_size: f64) -> Self {
        Plan {
            steps: tiles.saturating_sub(1),
            tile_size: floor_size / f64::from(tiles.max(1)),
        }
    }
}

/// How long, in simulated time, a stable sonar reading may take: a report comes at most every
/// 0.8 s, and two are needed.
const READING_PATIENCE: Duration = Duration::from_secs(5);

/// Real time the robot may take beyond an action's own duration before it counts as stuck.
const ACTION_PATIENCE: Duration = Duration::from_secs(10);

/// Real time to wait for the first connection.
const CONNECT_PATIENCE: Duration = Duration::from_secs(10);

/// Drives the measurement over `link`, whose config's `tile_ms` is the duration of each forward
/// move, and returns what it found. The robot must stand on the start-point facing north.
pub async fn measure(
    link: &mut RobotLink,
    clock: Clock,
    config: &RobotConfig,
    plan: Plan,
) -> Result<Calibration, CalibrateError> {
    if !(plan.tile_size.is_finite() && plan.tile_size > 0.0) || plan.steps == 0 {
        return Err(CalibrateError::Arguments(
            "the room needs at least 2 tiles and a floor size above 0",
        ));
    }
    let mut robot = Driving {
        link,
        clock,
        config,
    };
    robot.connected().await?;
    let mut samples = vec![Sample {
        moved_ms: 0.0,
        distance: robot.stable_reading().await?,
    }];
    robot.turn_around().await?;
    let mut forwards = 0;
    while forwards < plan.steps {
        if !robot.forward().await? {
            info!(after = forwards, "blocked: the end of sonar1's column");
            robot.act(Action::BackUp).await?;
            break;
        }
        forwards += 1;
        samples.push(Sample {
            moved_ms: f64::from(forwards) * config.tile_ms as f64,
            distance: robot.stable_reading().await?,
        });
        info!(sample = ?samples.last(), "sonar reading");
    }
    if samples.len() < 2 {
        robot.turn_around().await?;
        return Err(CalibrateError::TooFewSamples);
    }
    let line = fit(&samples).ok_or(CalibrateError::NoMotion)?;
    let speed = line.slope.abs();
    if speed < f64::EPSILON {
        return Err(CalibrateError::NoMotion);
    }
    let tile_ms = (plan.tile_size / speed).round() as u64;
    // Back to the start tile at the measured speed, with the link keeping its pose estimate:
    // sonar1 sees the robot all along its column, and the top wall, which the start tile lies
    // against, stops it; the link then recentres it on the start tile's centre.
    robot.turn_around().await?;
    robot.request(RobotRequest::Retime { tile_ms }).await?;
    // Where the robot is, by the fitted line at the last stop: sonar1 reads trunc(s − y), so
    // y lies half a unit past s − d on average.
    let driven = samples.last().map_or(0.0, |s| s.moved_ms);
    let sonar_y = config.geometry.sonar_start_at.y;
    let y = sonar_y - (line.intercept + line.slope * driven) + 0.5;
    let row = (y / plan.tile_size)
        .floor()
        .clamp(0.0, f64::from(plan.steps)) as u16;
    robot
        .request(RobotRequest::Begin {
            pose: Pose {
                pos: Pos::new(0, row),
                heading: Heading::North,
            },
            // No run: the calibration's lines carry no run id.
            run: 0,
        })
        .await?;
    for _ in 0..row {
        if !robot.forward().await? {
            warn!("blocked on the way back: the top wall came early");
            robot.act(Action::BackUp).await?;
            break;
        }
    }
    let back_at = robot.stable_reading().await.ok();
    let wall_clearance = match back_at {
        Some(_) => robot.wall_clearance(speed, plan.tile_size, sonar_y).await?,
        None => None,
    };
    let unsteady = unsteadiness(&samples);
    if let Some(u) = unsteady {
        warn!(
            first = u.first,
            second = u.second,
            "the speed changed while measuring: the frame rate is unsteady"
        );
    }
    Ok(Calibration {
        samples,
        speed,
        residual: line.residual,
        tile_size: plan.tile_size,
        tile_ms,
        back_at,
        wall_clearance,
        unsteady,
    })
}

/// The robot link, driven one action at a time.
struct Driving<'a> {
    link: &'a mut RobotLink,
    clock: Clock,
    config: &'a RobotConfig,
}

impl Driving<'_> {
    async fn connected(&mut self) -> Result<(), CalibrateError> {
        let first = tokio::time::timeout(CONNECT_PATIENCE, self.link.events.recv()).await;
        match first {
            Ok(Some(RobotEvent::Connected)) => Ok(()),
            Ok(Some(RobotEvent::Disconnected { reason })) => {
                Err(CalibrateError::Unreachable(reason))
            }
            Ok(Some(other)) => Err(CalibrateError::Unreachable(format!(
                "unexpected {other:?} before connecting"
            ))),
            Ok(None) => Err(CalibrateError::Unreachable("the link stopped".into())),
            Err(_) => Err(CalibrateError::Unreachable(format!(
                "no connection in {CONNECT_PATIENCE:?}"
            ))),
        }
    }

    /// The next event, failing if the link is lost.
    async fn event(&mut self) -> Result<RobotEvent, CalibrateError> {
        match self.link.events.recv().await {
            Some(RobotEvent::Disconnected { reason }) => Err(CalibrateError::LinkLost(reason)),
            Some(event) => Ok(event),
            None => Err(CalibrateError::LinkLost("the link stopped".into())),
        }
    }

    async fn request(&mut self, request: RobotRequest) -> Result<(), CalibrateError> {
        self.link
            .requests
            .send(request)
            .await
            .map_err(|_| CalibrateError::LinkLost("the link stopped".into()))
    }

    /// Carries out `action`; `false` if it was a forward move that was blocked.
    async fn act(&mut self, action: Action) -> Result<bool, CalibrateError> {
        self.request(RobotRequest::Act(action)).await?;
        let longest = Duration::from_millis(self.config.tile_ms.max(self.config.turn_ms));
        let patience = ACTION_PATIENCE + self.clock.to_real(longest);
        let outcome = tokio::time::timeout(patience, async {
            loop {
                match self.event().await? {
                    RobotEvent::Done(done) if done == action => return Ok(true),
                    RobotEvent::Blocked { .. } if action == Action::Forward => return Ok(false),
                    RobotEvent::Stalled => return Err(CalibrateError::Stuck(action)),
                    _ => {}
                }
            }
        })
        .await;
        outcome.unwrap_or(Err(CalibrateError::Stuck(action)))
    }

    async fn forward(&mut self) -> Result<bool, CalibrateError> {
        self.act(Action::Forward).await
    }

    /// Two right turns: from north to south, or back.
    async fn turn_around(&mut self) -> Result<(), CalibrateError> {
        for _ in 0..2 {
            self.act(Action::TurnRight).await?;
        }
        Ok(())
    }

    /// A timed move outside any action; whether something stopped it.
    async fn nudge(&mut self, forward: bool, ms: u64) -> Result<bool, CalibrateError> {
        self.request(RobotRequest::Nudge { forward, ms }).await?;
        let patience = ACTION_PATIENCE + self.clock.to_real(Duration::from_millis(ms));
        let outcome = tokio::time::timeout(patience, async {
            loop {
                if let RobotEvent::Nudged { blocked } = self.event().await? {
                    return Ok(blocked);
                }
            }
        })
        .await;
        let action = if forward {
            Action::Forward
        } else {
            Action::BackUp
        };
        outcome.unwrap_or(Err(CalibrateError::Stuck(action)))
    }

    /// From the start tile, facing north: where the top wall stops the robot's centre. The
    /// robot drives into the wall, then back from it by each of [`CLEARANCE_STEPS`] and into
    /// it again, with sonar1's reading at each place: every reading bounds the wall stop to a
    /// unit, shifted by how far back it was taken, and together they narrow it to about one
    /// frame's step. Then it returns to the tile's centre. `None` if no wall stopped it.
    async fn wall_clearance(
        &mut self,
        speed: f64,
        tile: f64,
        sonar_y: f64,
    ) -> Result<Option<Clearance>, CalibrateError> {
        let ms = |units: f64| (units / speed).round().max(1.0) as u64;
        let mut readings = Vec::new();
        for back in CLEARANCE_STEPS {
            if !self.nudge(true, ms(tile)).await? {
                warn!("no wall stopped the robot north of the start tile: wall_clearance not measured");
                return Ok(None);
            }
            if back > 0.0 {
                self.nudge(false, ms(back)).await?;
            }
            readings.push((back, self.stable_reading().await?));
        }
        info!(?readings, "sonar1 from the wall back");
        let found = wall_stop(&readings, sonar_y, tile);
        // Back to the centre, from where the last reading was taken.
        let last = CLEARANCE_STEPS[CLEARANCE_STEPS.len() - 1];
        let at = found.map_or(tile / 2.0, |c| c.units + last);
        let to_centre = tile / 2.0 - at;
        if to_centre.abs() > 0.05 {
            // Facing north: backward is south, away from the wall.
            self.nudge(to_centre < 0.0, ms(to_centre.abs())).await?;
        }
        if found.is_none() {
            warn!(
                ?readings,
                "sonar1's readings from the wall back disagree: wall_clearance not measured"
            );
        }
        Ok(found)
    }

    /// The start sonar's distance once it reports the same twice in a row.
    async fn stable_reading(&mut self) -> Result<i64, CalibrateError> {
        let patience = self.clock.to_real(READING_PATIENCE);
        let reading = tokio::time::timeout(patience, async {
            let mut last = None;
            loop {
                if let RobotEvent::Sonar(reading) = self.event().await? {
                    if reading.sonar != Sonar::Start {
                        continue;
                    }
                    if last == Some(reading.distance) {
                        return Ok(reading.distance);
                    }
                    last = Some(reading.distance);
                }
            }
        })
        .await;
        reading.unwrap_or_else(|_| {
            Err(CalibrateError::NotSeen {
                sonar: self.config.sonar_start.clone(),
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_covers_the_column_below_the_start() {
        assert_eq!(
            Plan::for_room(8, 24.0),
            Plan {
                steps: 7,
                tile_size: 3.0
            }
        );
    }
}
