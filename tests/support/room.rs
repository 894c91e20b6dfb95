//! Helpers shared by the virtual room's tests: rooms, a world stepper and a TCP client.
#![allow(dead_code)]

use futures_util::{SinkExt, StreamExt};
use gateway::testing::protocol::{Command, Event, JsonFrames};
use gateway::testing::room::config::Heading;
use gateway::testing::room::snapshot::{Activity, RoomSnapshot};
use gateway::testing::room::{RoomConfig, RoomHandle, World};
use tokio::net::TcpStream;
use tokio_util::codec::Framed;

pub fn room(name: &str) -> RoomConfig {
    let text = match name {
        "default" => include_str!("../../maps/rooms/default.json"),
        "empty" => include_str!("../../maps/rooms/empty.json"),
        "bar" => include_str!("../../maps/rooms/bar.json"),
        "cut-off" => include_str!("../../maps/rooms/cut-off.json"),
        other => panic!("no room {other}"),
    };
    RoomConfig::from_json(text).unwrap()
}

/// A room with the robot's centre at `(x, y)` floor units, facing `heading`.
pub fn room_with_robot(name: &str, x: f64, y: f64, heading: Heading) -> RoomConfig {
    let mut config = room(name);
    config.player.position.x = x / config.floor.size.x;
    config.player.position.y = y / config.floor.size.y;
    config.player.heading = heading;
    config
}

/// Steps until the robot stands still, returning every event; fails if it never does.
pub fn run_until_idle(world: &mut World) -> Vec<Event> {
    let mut events = Vec::new();
    for _ in 0..1_000_000 {
        if world.is_idle() {
            return events;
        }
        events.extend(world.step());
    }
    panic!("the robot never stopped");
}

pub fn run_frames(world: &mut World, frames: u64) -> Vec<Event> {
    (0..frames).flat_map(|_| world.step()).collect()
}

pub fn collisions(events: &[Event]) -> Vec<String> {
    events
        .iter()
        .filter_map(|e| match e {
            Event::Collision(c) => Some(c.object_name.clone()),
            _ => None,
        })
        .collect()
}

/// Waits until the room's ground truth satisfies `done`.
pub async fn wait_for_room(
    room: &RoomHandle,
    what: &str,
    mut done: impl FnMut(&RoomSnapshot) -> bool,
) -> RoomSnapshot {
    let mut watch = room.watch();
    within(what, async move {
        watch.wait_for(|s| done(s)).await.unwrap().clone()
    })
    .await
}

/// Sends `command` and waits until the robot has received it and is standing still again.
pub async fn drive(room: &RoomHandle, client: &mut Client, command: Command) -> RoomSnapshot {
    let sent = room.snapshot().commands + 1;
    client.send(command).await;
    wait_for_room(room, "the command to finish", |s| {
        s.commands >= sent && s.robot.activity == Activity::Idle
    })
    .await
}

/// A protocol client, reading with the same codec the gateway's robot link uses.
pub struct Client {
    frames: Framed<TcpStream, JsonFrames<Event>>,
}

impl Client {
    /// Connects and checks the greeting.
    pub async fn connect(room: &RoomHandle) -> Client {
        let stream = within("connect", TcpStream::connect(room.local_addr()))
            .await
            .unwrap();
        stream.set_nodelay(true).unwrap();
        let mut client = Client {
            frames: Framed::new(stream, JsonFrames::new()),
        };
        assert_eq!(client.next_event().await, Event::ready());
        client
    }

    pub async fn send(&mut self, command: Command) {
        self.frames.send(command).await.unwrap();
    }

    pub async fn next_event(&mut self) -> Event {
        within("an event", self.frames.next())
            .await
            .expect("the room closed the connection")
            .unwrap()
            .unwrap()
    }

    /// The next event, or `None` once the room has closed the connection.
    pub async fn try_next_event(&mut self) -> Option<Event> {
        within("an event or the end", self.frames.next())
            .await
            .map(|item| item.unwrap().unwrap())
    }

    /// The next collision's object name, skipping sonar reports.
    pub async fn next_collision(&mut self) -> String {
        loop {
            if let Event::Collision(c) = self.next_event().await {
                return c.object_name;
            }
        }
    }
}

#[allow(unused_imports)] // each test binary uses some
pub use super::{show_logs, within};
