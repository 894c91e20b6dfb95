//! The virtual room's server against every kind of client: exact output framing, bad input,
//! split and merged frames, huge lines, clients that vanish or never read.

use crate::support::room::*;
use gateway::testing::protocol::{Command, FLOOR_BORDER};
use gateway::testing::room::{self, RoomHandle};
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpSocket, TcpStream};

const FAST: f64 = 50.0;

/// The default room: at the start the robot faces the wall it touches, so every forward move is
/// answered by one `collision`, which tells a test its command arrived.
async fn start() -> RoomHandle {
    show_logs();
    room::spawn(room("default"), "127.0.0.1:0".parse().unwrap(), FAST)
        .await
        .unwrap()
}

async fn raw(room: &RoomHandle) -> TcpStream {
    let stream = within("connect", TcpStream::connect(room.local_addr()))
        .await
        .unwrap();
    stream.set_nodelay(true).unwrap();
    stream
}

/// Waits until the robot has received `count` commands in all.
async fn commands_reach(room: &RoomHandle, count: u64) {
    wait_for_room(room, "the commands", |s| s.commands >= count).await;
    assert_eq!(room.snapshot().commands, count, "more commands than sent");
}

#[tokio::test]
async fn events_are_framed_byte_exact() {
    let room = start().await;
    let mut lines = BufReader::new(raw(&room).await);
    let mut line = String::new();
    within("greeting", lines.read_line(&mut line))
        .await
        .unwrap();
    assert_eq!(line, ";{\"type\":\"webpage-ready\",\"arg\":{}};\n");

    lines
        .get_mut()
        .write_all(b";{\"type\":\"moveForward\",\"arg\":100};")
        .await
        .unwrap();
    let collision = ";{\"type\":\"collision\",\"arg\":{\"objectName\":\"floor-border\"}};\n";
    let sonar = ";{\"type\":\"sonar-activated\",\"arg\":{\"sonarName\":\"sonar1\",\"distance\":-1,\"axis\":\"y\"}};\n";
    let (mut saw_collision, mut saw_sonar) = (false, false);
    while !(saw_collision && saw_sonar) {
        line.clear();
        within("an event", lines.read_line(&mut line))
            .await
            .unwrap();
        match line.as_str() {
            l if l == collision => saw_collision = true,
            l if l == sonar => saw_sonar = true,
            other => panic!("unexpected bytes {other:?}"),
        }
    }
}

#[tokio::test]
async fn every_client_is_greeted_and_receives_every_event() {
    let room = start().await;
    let mut first = Client::connect(&room).await;
    let mut second = Client::connect(&room).await;
    let mut third = Client::connect(&room).await;
    first.send(Command::MoveForward(100)).await;
    assert_eq!(first.next_collision().await, FLOOR_BORDER);
    assert_eq!(second.next_collision().await, FLOOR_BORDER);
    assert_eq!(third.next_collision().await, FLOOR_BORDER);
    third.send(Command::MoveForward(100)).await;
    assert_eq!(first.next_collision().await, FLOOR_BORDER);
}

#[tokio::test]
async fn bad_frames_are_dropped_and_the_client_is_still_served() {
    let room = start().await;
    let mut client = Client::connect(&room).await;
    let mut stream = raw(&room).await;
    stream
        .write_all(
            concat!(
                ";{not json};",
                "{\"type\":\"jump\",\"arg\":1};",
                "{\"type\":\"turnLeft\",\"arg\":\"soon\"};",
                "{\"type\":\"turnRight\"};",
                "[1,2,3];\u{0}\u{ff};",
                "{\"type\":\"moveForward\",\"arg\":100};"
            )
            .as_bytes(),
        )
        .await
        .unwrap();
    assert_eq!(client.next_collision().await, FLOOR_BORDER);
    commands_reach(&room, 1).await;
    stream
        .write_all(b";{\"type\":\"moveForward\",\"arg\":100};")
        .await
        .unwrap();
    commands_reach(&room, 2).await;
}

#[tokio::test]
async fn several_frames_in_one_read_are_all_taken() {
    let room = start().await;
    let mut stream = raw(&room).await;
    let frame = ";{\"type\":\"moveForward\",\"arg\":100};\n";
    stream.write_all(frame.repeat(20).as_bytes()).await.unwrap();
    commands_reach(&room, 20).await;
}

#[tokio::test]
async fn a_frame_split_across_reads_is_put_back_together() {
    let room = start().await;
    let mut client = Client::connect(&room).await;
    let mut stream = raw(&room).await;
    for byte in b";{\"type\":\"moveForward\",\"arg\":100};" {
        stream.write_all(&[*byte]).await.unwrap();
        stream.flush().await.unwrap();
        tokio::task::yield_now().await;
    }
    assert_eq!(client.next_collision().await, FLOOR_BORDER);
    commands_reach(&room, 1).await;
}

#[tokio::test]
async fn a_10_mb_line_is_discarded_and_the_next_frame_is_taken() {
    let room = start().await;
    let mut bystander = Client::connect(&room).await;
    let mut stream = raw(&room).await;
    let junk = vec![b'x'; 10 * 1024 * 1024];
    within("the 10 MB write", stream.write_all(&junk))
        .await
        .unwrap();
    bystander.send(Command::MoveForward(100)).await;
    assert_eq!(bystander.next_collision().await, FLOOR_BORDER);
    stream
        .write_all(b";{\"type\":\"moveForward\",\"arg\":100};")
        .await
        .unwrap();
    commands_reach(&room, 2).await;
    assert_eq!(bystander.next_collision().await, FLOOR_BORDER);
}

#[tokio::test]
async fn a_client_leaving_mid_frame_harms_no_one() {
    let room = start().await;
    let mut client = Client::connect(&room).await;
    for _ in 0..10 {
        let mut stream = raw(&room).await;
        stream.write_all(b";{\"type\":\"moveFor").await.unwrap();
        drop(stream);
    }
    let mut stream = raw(&room).await;
    stream
        .write_all(b";{\"type\":\"moveForward\"")
        .await
        .unwrap();
    stream.shutdown().await.unwrap();
    // The room answers the half-closed client's end by closing the connection.
    let mut rest = Vec::new();
    within("the room to close", stream.read_to_end(&mut rest))
        .await
        .unwrap();
    assert!(rest.starts_with(b";{\"type\":\"webpage-ready\",\"arg\":{}};\n"));
    client.send(Command::MoveForward(100)).await;
    assert_eq!(client.next_collision().await, FLOOR_BORDER);
    assert_eq!(room.snapshot().commands, 1, "no cut frame was taken");
}

#[tokio::test]
async fn a_client_that_never_reads_does_not_hold_up_the_others() {
    // Fast time: sonar1 reports the idle robot 6250 times a (real) second, to every client.
    show_logs();
    let room = room::spawn(room("default"), "127.0.0.1:0".parse().unwrap(), 5000.0)
        .await
        .unwrap();
    let socket = TcpSocket::new_v4().unwrap();
    socket.set_recv_buffer_size(1024).unwrap();
    let _sleeper = within("connect", socket.connect(room.local_addr()))
        .await
        .unwrap();
    let mut client = Client::connect(&room).await;
    for round in 1..=1000 {
        client.send(Command::MoveForward(100)).await;
        assert_eq!(client.next_collision().await, FLOOR_BORDER, "round {round}");
    }
}

#[tokio::test]
async fn clients_come_and_go_and_the_room_stops_cleanly() {
    let room = start().await;
    for _ in 0..50 {
        drop(raw(&room).await);
    }
    let mut client = Client::connect(&room).await;
    client.send(Command::MoveForward(100)).await;
    assert_eq!(client.next_collision().await, FLOOR_BORDER);
    let addr = room.local_addr();
    within("shutdown", room.shutdown()).await;
    // The room closes the connection: reading ends.
    while client.try_next_event().await.is_some() {}
    assert!(
        TcpStream::connect(addr).await.is_err(),
        "no longer listening"
    );
}

#[tokio::test]
async fn a_room_filled_by_local_clients_still_takes_the_gateways_own_link() {
    let room = start().await;
    let mut others = Vec::new();
    for _ in 0..room::MAX_CLIENTS {
        let mut lines = BufReader::new(raw(&room).await);
        let mut greeting = String::new();
        within("a greeting", lines.read_line(&mut greeting))
            .await
            .unwrap();
        others.push(lines);
    }
    // One more is turned away: closed without a greeting.
    let mut refused = raw(&room).await;
    let mut rest = Vec::new();
    within("the refusal", refused.read_to_end(&mut rest))
        .await
        .unwrap();
    assert!(rest.is_empty(), "{rest:?}");

    // The gateway's link, announced, is served.
    let socket = TcpSocket::new_v4().unwrap();
    socket.bind("127.0.0.1:0".parse().unwrap()).unwrap();
    room.reserve_for()(socket.local_addr().unwrap());
    let own = within("connect", socket.connect(room.local_addr()))
        .await
        .unwrap();
    let mut lines = BufReader::new(own);
    let mut greeting = String::new();
    within("the link's greeting", lines.read_line(&mut greeting))
        .await
        .unwrap();
    assert_eq!(greeting, ";{\"type\":\"webpage-ready\",\"arg\":{}};\n");
    drop(others);
}
