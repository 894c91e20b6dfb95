//! A gateway on a site: it says it is there, and obeys START and STOP from the site's broker
//! only when they carry the site's signature, for it, on time and once. The broker here takes
//! anyone (it is anonymous on loopback), as a careless site's might: that must not be enough
//! to move the robot.

use crate::support::*;
use gateway::testing::mqtt::{start_embedded_broker, Message, Mqtt, MqttConfig, MqttSession};
use gateway::testing::site::{
    load_or_create_key, Order, SignedAnswer, SiteCommand, SiteConfig, SiteKey, Topics,
};
use shared::state::Phase;
use std::net::SocketAddr;
use std::time::{SystemTime, UNIX_EPOCH};
use tokio_util::sync::CancellationToken;

fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_millis() as u64
}

fn order(order: Order, request: &str, at_ms: u64) -> SiteCommand {
    SiteCommand {
        robot: "kitchen".into(),
        order,
        user: "olga".into(),
        request: request.into(),
        at_ms,
    }
}

/// The next message on `topic`, skipping others.
async fn next_on(session: &mut MqttSession, topic: &str) -> Message {
    within(&format!("a message on {topic}"), async {
        loop {
            let message = session.messages.recv().await.expect("the session runs");
            if message.topic == topic {
                return message;
            }
        }
    })
    .await
}

/// The answer in `message`, which must carry the kitchen's signature.
fn answer_of(message: &Message, key: &SiteKey) -> serde_json::Value {
    let signed: SignedAnswer = serde_json::from_slice(&message.payload).expect("an answer");
    let answer = signed.open("kitchen", key).expect("signed by the kitchen");
    serde_json::to_value(answer).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn attack_r_start_r_stop_over_the_site_only_with_its_signature_on_time_and_once() {
    let _turn = my_turn().await;
    let dir = temp_dir("site");
    // The site's broker, and the fleet's side of it: anyone may connect and publish.
    let broker = start_embedded_broker(SocketAddr::from(([127, 0, 0, 1], 0)), None)
        .await
        .unwrap();
    let fleet = Mqtt::new(&MqttConfig::default(), broker.address()).unwrap();
    let topics = Topics::new("home", "kitchen");
    let end = CancellationToken::new();
    let mut listener = fleet.session(
        "fleet",
        vec![topics.presence.clone(), topics.answer.clone()],
        end.clone(),
    );
    let mut config = calm_config(&dir);
    config.mqtt.broker = Some(broker.address().to_string());
    config.site = Some(SiteConfig {
        name: "home".into(),
        robot: Some("kitchen".into()),
        key_file: dir.join("site-key"),
        command_window_ms: 5_000,
    });
    let system = gateway::testing::serve::System::start(config)
        .await
        .expect("the system starts");
    let presence = next_on(&mut listener, &topics.presence).await;
    assert_eq!(&presence.payload[..], b"online");
    wait_ready(&system).await;
    // The gateway made the site's key; the fleet has a copy.
    let key = load_or_create_key(&dir.join("site-key")).unwrap();
    let fleet_end = CancellationToken::new();
    let commands = fleet.session("fleet-commands", Vec::new(), fleet_end.clone());
    wait_connected(&commands).await;
    let send = |signed: &gateway::testing::site::Signed| {
        let json = serde_json::to_vec(signed).unwrap();
        assert!(commands.publisher.publish(&topics.command, json));
    };

    // Forged, for another robot, or out of time: ignored, no answer.
    let forged = order(Order::Start, "f1", now_ms())
        .sign(&SiteKey::new(b"a key that is not the site's, long enough").unwrap());
    send(&forged);
    let mut elsewhere = order(Order::Start, "o1", now_ms());
    elsewhere.robot = "hall".into();
    send(&elsewhere.sign(&key));
    send(&order(Order::Start, "s1", now_ms() - 60_000).sign(&key));
    // Then the real START: the first answer is its.
    let start = order(Order::Start, "r1", now_ms()).sign(&key);
    send(&start);
    let answer = answer_of(&next_on(&mut listener, &topics.answer).await, &key);
    assert_eq!(answer["request"], "r1", "{answer}");
    assert_eq!(answer["accepted"], true, "{answer}");
    let state = wait_for(&system, "cleaning for olga", |s| {
        s.run.phase == Phase::Cleaning && s.run.started_by.as_deref() == Some("olga")
    })
    .await;
    assert_eq!(state.run.phase, Phase::Cleaning);

    // A replay of that START gets nothing (obeyed, it would be refused as "already going").
    send(&start);
    send(&order(Order::Stop, "r2", now_ms()).sign(&key));
    let answer = answer_of(&next_on(&mut listener, &topics.answer).await, &key);
    assert_eq!(answer["request"], "r2", "the replay was answered: {answer}");
    assert_eq!(answer["accepted"], true, "{answer}");
    wait_ended(&system).await;

    // A command the gateway's own rules refuse (STOP with no run going) is answered with why.
    send(&order(Order::Stop, "r3", now_ms()).sign(&key));
    let answer = answer_of(&next_on(&mut listener, &topics.answer).await, &key);
    assert_eq!(answer["request"], "r3");
    assert_eq!(answer["accepted"], false);
    assert!(
        answer["reason"]
            .as_str()
            .is_some_and(|r| r.contains("no run")),
        "{answer}"
    );

    // Stopping says so: the retained presence reads offline.
    system.shutdown().await;
    let mut late = fleet.session("late-reader", vec![topics.presence.clone()], end.clone());
    let presence = next_on(&mut late, &topics.presence).await;
    assert_eq!(&presence.payload[..], b"offline");
    fleet_end.cancel();
    end.cancel();
    broker.stop();
}

async fn wait_connected(session: &MqttSession) {
    let mut connected = session.connected.clone();
    within("the fleet connects", async {
        while !*connected.borrow_and_update() {
            connected.changed().await.unwrap();
        }
    })
    .await;
}
