//! The robot link against the real virtual room on loopback, and against a fake robot made of a
//! bare `TcpListener`, which sees every byte the link writes and sends what a test wants.
//!
//! Time runs at a scale of 50, in the room and in the link's clock alike. Timeouts are only
//! guards; every wait is for an event or for the room's ground truth.

use crate::support::{show_logs, within};
use gateway::testing::clock::Clock;
use gateway::testing::protocol::{Command, JsonFrames};
use gateway::testing::robot::{self, RobotConfig, RobotLink};
use gateway::testing::room::config::Heading;
use gateway::testing::room::snapshot::{Activity, RoomSnapshot};
use gateway::testing::room::{self as virtual_room, RoomConfig, RoomHandle};
use gateway::testing::supervisor::{RobotEvent, RobotRequest, Sonar, SonarReading};
use shared::Action;
use std::net::SocketAddr;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::time::Instant;
use tokio_util::codec::Decoder;
use tokio_util::sync::CancellationToken;

const SCALE: f64 = 50.0;

fn room_config(json: &str) -> RoomConfig {
    RoomConfig::from_json(json).unwrap()
}

fn default_room() -> RoomConfig {
    room_config(include_str!("../../maps/rooms/default.json"))
}

/// The empty room with the robot's centre at `(x, y)` floor units, facing `heading`.
fn empty_room_with_robot(x: f64, y: f64, heading: Heading) -> RoomConfig {
    let mut config = room_config(include_str!("../../maps/rooms/empty.json"));
    config.player.position.x = x / config.floor.size.x;
    config.player.position.y = y / config.floor.size.y;
    config.player.heading = heading;
    config
}

/// A running link with its clock and its shutdown.
struct Link {
    link: RobotLink,
    shutdown: CancellationToken,
}

impl Drop for Link {
    fn drop(&mut self) {
        self.shutdown.cancel();
    }
}

impl Link {
    fn start(config: RobotConfig, address: SocketAddr, scale: f64) -> Link {
        let shutdown = CancellationToken::new();
        let clock = Clock::scaled(scale).unwrap();
        let link = robot::spawn(
            config,
            (8, 8),
            address.to_string(),
            None,
            clock,
            shutdown.clone(),
        );
        Link { link, shutdown }
    }

    async fn request(&self, request: RobotRequest) {
        self.link.requests.send(request).await.unwrap();
    }

    async fn act(&self, action: Action) {
        self.request(RobotRequest::Act(action)).await;
    }

    async fn event(&mut self) -> RobotEvent {
        within("a robot event", self.link.events.recv())
            .await
            .expect("the link stopped")
    }

    /// The next event that is not a sonar report or an action's cost.
    async fn control_event(&mut self) -> RobotEvent {
        loop {
            match self.event().await {
                RobotEvent::Sonar(_) | RobotEvent::Effort { .. } => continue,
                event => return event,
            }
        }
    }

    async fn sonar(&mut self) -> SonarReading {
        loop {
            if let RobotEvent::Sonar(reading) = self.event().await {
                return reading;
            }
        }
    }
}

/// Waits until the room's robot has received `commands` commands and stands still.
async fn idle_after(room: &RoomHandle, commands: u64) -> RoomSnapshot {
    let mut watch = room.watch();
    within("the robot to stand still", async move {
        watch
            .wait_for(|s| s.commands >= commands && s.robot.activity == Activity::Idle)
            .await
            .unwrap()
            .clone()
    })
    .await
}

async fn room_and_link(config: RoomConfig, robot: RobotConfig) -> (RoomHandle, Link) {
    show_logs();
    let room = virtual_room::spawn(config, SocketAddr::from(([127, 0, 0, 1], 0)), SCALE)
        .await
        .unwrap();
    let mut link = Link::start(robot, room.local_addr(), SCALE);
    assert_eq!(link.control_event().await, RobotEvent::Connected);
    (room, link)
}

fn close(a: f64, b: f64, tolerance: f64) -> bool {
    (a - b).abs() <= tolerance
}

// The real virtual room.

#[tokio::test]
async fn a_forward_move_moves_exactly_one_tile() {
    let (room, mut link) = room_and_link(
        empty_room_with_robot(1.5, 1.5, Heading::East),
        RobotConfig::default(),
    )
    .await;
    for (n, x) in [(2, 4.5), (3, 7.5)] {
        link.act(Action::Forward).await;
        assert_eq!(
            link.control_event().await,
            RobotEvent::Done(Action::Forward)
        );
        // The connection's alarm is the first command.
        let robot = idle_after(&room, n).await.robot;
        assert!(close(robot.position.x, x, 1e-6), "{robot:?}");
        assert_eq!(robot.position.y, 1.5);
    }
}

#[tokio::test]
async fn a_turn_turns_90_degrees_in_place() {
    let (room, mut link) = room_and_link(default_room(), RobotConfig::default()).await;
    let start = room.snapshot().robot.position;
    let mut commands = 1;
    for (action, heading) in [
        (Action::TurnRight, 90.0),
        (Action::TurnRight, 180.0),
        (Action::TurnLeft, 90.0),
    ] {
        link.act(action).await;
        assert_eq!(link.control_event().await, RobotEvent::Done(action));
        commands += 1;
        let robot = idle_after(&room, commands).await.robot;
        assert_eq!(robot.heading_deg, heading);
        assert_eq!(robot.position, start);
    }
}

/// A robot four times slower than the shipped rooms' (one tile per second), for the back-up
/// tests: the time a blocked move had moved is measured across the loopback, and its real-time
/// latency weighs fifty times more in simulated time; against a slow robot it stays a small
/// part of a tile.
fn slow(mut config: RoomConfig) -> (RoomConfig, RobotConfig) {
    config.player.speed = 0.05;
    let robot = RobotConfig {
        tile_ms: 1000,
        ..RobotConfig::default()
    };
    (config, robot)
}

#[tokio::test]
async fn a_forward_into_the_wall_is_blocked_and_the_back_up_keeps_the_robot_on_its_tile() {
    // The start-point faces the top wall: the first step already collides.
    let (room, robot) = slow(default_room());
    let (room, mut link) = room_and_link(room, robot).await;
    link.act(Action::Forward).await;
    assert_eq!(
        link.control_event().await,
        RobotEvent::Blocked { wall: true }
    );
    link.act(Action::BackUp).await;
    assert_eq!(link.control_event().await, RobotEvent::Done(Action::BackUp));
    let robot = room.snapshot().robot;
    assert!(close(robot.position.y, 1.5, 0.5), "{robot:?}");
    assert_eq!(robot.position.x, 1.5);
}

#[tokio::test]
async fn a_forward_blocked_halfway_backs_up_to_the_tile_centre() {
    // A box ends 1.5 units ahead of the robot.
    let json = r#"{
        "floor": { "size": { "x": 24, "y": 24 } },
        "player": { "position": { "x": 0.0625, "y": 0.3125 }, "speed": 0.2, "footprint": 3 },
        "staticObstacles": [
            { "name": "box", "centerPosition": { "x": 0.0625, "y": 0.125 }, "size": { "x": 0.125, "y": 0.125 } }
        ]
    }"#;
    let (room, robot) = slow(room_config(json));
    let (room, mut link) = room_and_link(room, robot).await;
    link.act(Action::Forward).await;
    assert_eq!(
        link.control_event().await,
        RobotEvent::Blocked { wall: false }
    );
    let blocked = idle_after(&room, 2).await.robot;
    assert!(
        close(blocked.position.y, 6.0, 1e-6),
        "stopped at the box: {blocked:?}"
    );
    link.act(Action::BackUp).await;
    assert_eq!(link.control_event().await, RobotEvent::Done(Action::BackUp));
    let back = idle_after(&room, 3).await.robot;
    assert!(
        close(back.position.y, 7.5, 0.5),
        "back on the tile centre: {back:?}"
    );
    assert_eq!(back.position.x, 1.5);
}

#[tokio::test]
async fn sonar1_reports_are_the_start_sonar() {
    let (_room, mut link) = room_and_link(default_room(), RobotConfig::default()).await;
    assert_eq!(
        link.sonar().await,
        SonarReading {
            sonar: Sonar::Start,
            distance: -1,
            axis: "y".into(),
            tile: Some(0),
        }
    );
}

#[tokio::test]
async fn sonar_names_are_configurable() {
    let renamed = include_str!("../../maps/rooms/default.json")
        .replace("\"sonar1\"", "\"sonar-1\"")
        .replace("\"sonar2\"", "\"sonar-2\"");
    let robot = RobotConfig {
        sonar_start: "sonar-1".into(),
        sonar_end: "sonar-2".into(),
        ..RobotConfig::default()
    };
    let (_room, mut link) = room_and_link(room_config(&renamed), robot).await;
    assert_eq!(link.sonar().await.sonar, Sonar::Start);
    drop(link);

    let (_room, mut link) = room_and_link(room_config(&renamed), RobotConfig::default()).await;
    assert_eq!(link.sonar().await.sonar, Sonar::Other("sonar-1".into()));

    let mut end = default_room();
    end.player.position.x = 22.5 / 24.0;
    end.player.position.y = 22.5 / 24.0;
    let (_room, mut link) = room_and_link(end, RobotConfig::default()).await;
    assert_eq!(
        link.sonar().await,
        SonarReading {
            sonar: Sonar::End,
            distance: 1,
            axis: "x".into(),
            tile: Some(7),
        }
    );
}

// A fake robot: a bare listener that sees the link's bytes.

/// What the fake robot read in one `read`: each must be whole frames.
struct Peer {
    stream: TcpStream,
    codec: JsonFrames<Command>,
    pending: bytes::BytesMut,
}

impl Peer {
    async fn accept(listener: &TcpListener) -> Peer {
        let (stream, _) = within("the link to connect", listener.accept())
            .await
            .unwrap();
        Peer {
            stream,
            codec: JsonFrames::new(),
            pending: bytes::BytesMut::new(),
        }
    }

    /// The next command, checking that every read holds whole frames only.
    async fn command(&mut self) -> (Command, Instant) {
        loop {
            if let Some(item) = self.codec.decode(&mut self.pending).unwrap() {
                return (item.unwrap(), Instant::now());
            }
            let mut chunk = [0u8; 1024];
            let n = within("a command", self.stream.read(&mut chunk))
                .await
                .unwrap();
            assert!(n > 0, "the link closed the connection");
            let chunk = &chunk[..n];
            assert!(
                chunk.starts_with(b";") && chunk.ends_with(b";\n"),
                "a read with a partial frame: {:?}",
                String::from_utf8_lossy(chunk)
            );
            self.pending.extend_from_slice(chunk);
        }
    }

    async fn raw(&mut self) -> Vec<u8> {
        assert!(self.pending.is_empty());
        let mut chunk = [0u8; 1024];
        let n = within("a command", self.stream.read(&mut chunk))
            .await
            .unwrap();
        chunk[..n].to_vec()
    }

    async fn say(&mut self, text: &str) {
        self.stream.write_all(text.as_bytes()).await.unwrap();
    }

    async fn collision(&mut self) {
        self.say(";{\"type\":\"collision\",\"arg\":{\"objectName\":\"cat\"}};\n")
            .await;
    }
}

async fn fake_robot(config: RobotConfig, scale: f64) -> (TcpListener, Link) {
    show_logs();
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let link = Link::start(config, listener.local_addr().unwrap(), scale);
    (listener, link)
}

#[tokio::test]
async fn every_connection_starts_with_an_alarm_and_every_frame_is_one_write() {
    let (listener, mut link) = fake_robot(RobotConfig::default(), SCALE).await;
    let mut peer = Peer::accept(&listener).await;
    assert_eq!(link.control_event().await, RobotEvent::Connected);
    assert_eq!(peer.raw().await, b";{\"type\":\"alarm\"};\n");
    link.act(Action::Forward).await;
    assert_eq!(
        peer.raw().await,
        b";{\"type\":\"moveForward\",\"arg\":250};\n"
    );
    assert_eq!(
        link.control_event().await,
        RobotEvent::Done(Action::Forward)
    );
    link.act(Action::TurnLeft).await;
    assert_eq!(peer.raw().await, b";{\"type\":\"turnLeft\",\"arg\":300};\n");
}

#[tokio::test]
async fn nothing_is_sent_while_a_turn_runs() {
    let (listener, mut link) = fake_robot(RobotConfig::default(), SCALE).await;
    let mut peer = Peer::accept(&listener).await;
    assert_eq!(peer.command().await.0, Command::Alarm);
    assert_eq!(link.control_event().await, RobotEvent::Connected);
    link.act(Action::TurnLeft).await;
    let (turn, turned_at) = peer.command().await;
    assert_eq!(turn, Command::TurnLeft(300));
    // Mid-turn: an action (a caller's bug, rejected) and an alarm (deferred to the turn's end).
    link.act(Action::Forward).await;
    link.request(RobotRequest::Alarm).await;
    let (alarm, alarmed_at) = peer.command().await;
    assert_eq!(alarm, Command::Alarm);
    let turn_real = Duration::from_millis(300).div_f64(SCALE);
    assert!(
        alarmed_at - turned_at >= turn_real,
        "alarm {:?} after the turn began",
        alarmed_at - turned_at
    );
    link.act(Action::TurnRight).await;
    assert_eq!(
        peer.command().await.0,
        Command::TurnRight(300),
        "the forward move asked for mid-turn was never sent"
    );
    assert_eq!(
        link.control_event().await,
        RobotEvent::Done(Action::TurnRight),
        "the turn cancelled by the alarm reported nothing"
    );
}

#[tokio::test]
async fn only_a_collision_during_a_forward_move_blocks_it() {
    // No latency allowance: the back-up is the time measured.
    let config = RobotConfig {
        latency_ms: 0,
        ..RobotConfig::default()
    };
    let (listener, mut link) = fake_robot(config, SCALE).await;
    let mut peer = Peer::accept(&listener).await;
    assert_eq!(peer.command().await.0, Command::Alarm);
    assert_eq!(link.control_event().await, RobotEvent::Connected);
    peer.collision().await;
    link.act(Action::TurnRight).await;
    assert_eq!(peer.command().await.0, Command::TurnRight(300));
    peer.collision().await;
    assert_eq!(
        link.control_event().await,
        RobotEvent::Done(Action::TurnRight)
    );

    link.act(Action::Forward).await;
    assert_eq!(peer.command().await.0, Command::MoveForward(250));
    // The fake robot moves for 4 real ms, 200 simulated, before it hits something.
    tokio::time::sleep(Duration::from_millis(4)).await;
    peer.collision().await;
    assert_eq!(
        link.control_event().await,
        RobotEvent::Blocked { wall: false }
    );
    link.act(Action::BackUp).await;
    match peer.command().await.0 {
        Command::MoveBackward(ms) => assert!((200..=250).contains(&ms), "backs up {ms} ms"),
        other => panic!("expected a back-up, got {other:?}"),
    }
    assert_eq!(link.control_event().await, RobotEvent::Done(Action::BackUp));
}

#[tokio::test]
async fn a_back_up_under_one_frame_is_not_sent() {
    // Real time, so the collision sent at once arrives well within a frame.
    let (listener, mut link) = fake_robot(RobotConfig::default(), 1.0).await;
    let mut peer = Peer::accept(&listener).await;
    assert_eq!(peer.command().await.0, Command::Alarm);
    assert_eq!(link.control_event().await, RobotEvent::Connected);
    link.act(Action::Forward).await;
    assert_eq!(peer.command().await.0, Command::MoveForward(250));
    peer.collision().await;
    assert_eq!(
        link.control_event().await,
        RobotEvent::Blocked { wall: false }
    );
    link.act(Action::BackUp).await;
    assert_eq!(link.control_event().await, RobotEvent::Done(Action::BackUp));
    link.act(Action::TurnLeft).await;
    assert_eq!(peer.command().await.0, Command::TurnLeft(300));
}

#[tokio::test]
async fn malformed_and_unknown_frames_from_the_robot_are_dropped() {
    let (listener, mut link) = fake_robot(RobotConfig::default(), SCALE).await;
    let mut peer = Peer::accept(&listener).await;
    assert_eq!(link.control_event().await, RobotEvent::Connected);
    peer.say(";{not json};\n;{\"type\":\"teleport\",\"arg\":{}};\n;[1,2];")
        .await;
    peer.say(";{\"type\":\"sonar-activated\",\"arg\":{\"sonarName\":\"sonar2\",\"distance\":3,\"axis\":\"x\"}};\n")
        .await;
    assert_eq!(
        link.event().await,
        RobotEvent::Sonar(SonarReading {
            sonar: Sonar::End,
            distance: 3,
            axis: "x".into(),
            tile: Some(6),
        }),
        "still connected, nothing else reported"
    );
}

#[tokio::test]
async fn the_link_reconnects_after_the_robot_hangs_up_and_forgets_the_pending_action() {
    let (listener, mut link) = fake_robot(RobotConfig::default(), SCALE).await;
    let mut peer = Peer::accept(&listener).await;
    assert_eq!(peer.command().await.0, Command::Alarm);
    assert_eq!(link.control_event().await, RobotEvent::Connected);
    link.act(Action::Forward).await;
    assert_eq!(peer.command().await.0, Command::MoveForward(250));
    drop(peer);
    let RobotEvent::Disconnected { reason } = link.control_event().await else {
        panic!("expected Disconnected");
    };
    assert!(reason.contains("closed"), "{reason}");

    let mut peer = Peer::accept(&listener).await;
    assert_eq!(link.control_event().await, RobotEvent::Connected);
    assert_eq!(
        peer.command().await.0,
        Command::Alarm,
        "an alarm on every connection"
    );
    link.act(Action::TurnLeft).await;
    assert_eq!(peer.command().await.0, Command::TurnLeft(300));
    assert_eq!(
        link.control_event().await,
        RobotEvent::Done(Action::TurnLeft),
        "the forward move lost with the connection is never reported done"
    );
}

#[tokio::test]
async fn requests_while_the_robot_is_unreachable_are_dropped() {
    let (listener, mut link) = fake_robot(RobotConfig::default(), SCALE).await;
    let address = listener.local_addr().unwrap();
    let peer = Peer::accept(&listener).await;
    assert_eq!(link.control_event().await, RobotEvent::Connected);
    drop(listener);
    drop(peer);
    assert!(matches!(
        link.control_event().await,
        RobotEvent::Disconnected { .. }
    ));
    link.act(Action::Forward).await;
    let listener = TcpListener::bind(address).await.unwrap();
    let mut peer = Peer::accept(&listener).await;
    assert_eq!(link.control_event().await, RobotEvent::Connected);
    assert_eq!(peer.command().await.0, Command::Alarm);
    link.act(Action::TurnRight).await;
    assert_eq!(
        peer.command().await.0,
        Command::TurnRight(300),
        "the forward move asked for while unreachable was dropped"
    );
}

#[tokio::test]
async fn an_unreachable_robot_is_reported_once_and_the_link_keeps_trying() {
    show_logs();
    // A port nobody listens on: bind one, note it, close it.
    let address = TcpListener::bind("127.0.0.1:0")
        .await
        .unwrap()
        .local_addr()
        .unwrap();
    let config = RobotConfig {
        reconnect_max_ms: 400,
        ..RobotConfig::default()
    };
    let mut link = Link::start(config, address, SCALE);
    let RobotEvent::Disconnected { reason } = link.control_event().await else {
        panic!("expected Disconnected");
    };
    assert!(reason.contains("cannot connect"), "{reason}");
    let listener = TcpListener::bind(address).await.unwrap();
    let _peer = Peer::accept(&listener).await;
    assert_eq!(
        link.control_event().await,
        RobotEvent::Connected,
        "no Disconnected for every failed attempt"
    );
}

#[tokio::test]
async fn shutdown_stops_the_robot_and_ends_the_link() {
    let (listener, mut link) = fake_robot(RobotConfig::default(), SCALE).await;
    let mut peer = Peer::accept(&listener).await;
    assert_eq!(peer.command().await.0, Command::Alarm);
    assert_eq!(link.control_event().await, RobotEvent::Connected);
    link.act(Action::Forward).await;
    assert_eq!(peer.command().await.0, Command::MoveForward(250));
    link.shutdown.cancel();
    assert_eq!(peer.command().await.0, Command::Alarm);
    assert_eq!(
        within("the link to end", link.link.events.recv()).await,
        None
    );
}
