//! A three-node NATS cluster of a test's own (Debian's `nats-server`, 2.9), each node with
//! JetStream and an MQTT listener, streams replicated on all three: the clustered broker a site
//! can stand on, which keeps retained messages when a node dies.

use gateway::testing::mqtt::{BrokerAddress, Mqtt, MqttConfig};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// The nats-server binary, if installed (Debian puts it in /usr/sbin).
pub fn nats_or_skip(what: &str) -> Option<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::env::var_os("PATH")
        .map(|path| std::env::split_paths(&path).collect())
        .unwrap_or_default();
    dirs.push(PathBuf::from("/usr/sbin"));
    let binary = dirs
        .into_iter()
        .map(|dir| dir.join("nats-server"))
        .find(|candidate| candidate.is_file());
    if binary.is_none() {
        assert!(
            std::env::var_os("CI").is_none(),
            "nats-server is not installed, and CI must run {what}"
        );
        eprintln!("skipped {what}: nats-server is not installed");
    }
    binary
}

/// How long the nodes may take to agree on their streams' leaders, at start or after a node
/// died.
const SETTLE_WITHIN: Duration = Duration::from_secs(60);

/// A free port on loopback, for a node's listener.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// Three nodes on loopback; dropped, it kills what is left of them.
pub struct NatsCluster {
    nodes: Vec<Option<Child>>,
    pub mqtt_ports: Vec<u16>,
    dir: PathBuf,
}

impl NatsCluster {
    /// Starts the three nodes in `dir` and waits until a retained message published on the
    /// first is read on every node: JetStream has its leaders, MQTT works everywhere.
    pub async fn start(binary: &Path, dir: &Path) -> NatsCluster {
        let ports: Vec<[u16; 3]> = (0..3)
            .map(|_| [free_port(), free_port(), free_port()])
            .collect();
        let routes: Vec<String> = ports
            .iter()
            .map(|[_, route, _]| format!("nats-route://127.0.0.1:{route}"))
            .collect();
        let mut nodes = Vec::new();
        for (i, [client, route, mqtt]) in ports.iter().enumerate() {
            let own = dir.join(format!("n{i}"));
            std::fs::create_dir_all(&own).unwrap();
            let config = format!(
                "server_name: n{i}\n\
                 listen: 127.0.0.1:{client}\n\
                 jetstream {{ store_dir: \"{store}\", max_memory_store: 64MB, max_file_store: 256MB }}\n\
                 cluster {{ name: ddr, listen: 127.0.0.1:{route}, routes: [{routes}] }}\n\
                 mqtt {{ listen: 127.0.0.1:{mqtt}, stream_replicas: 3 }}\n",
                store = own.join("js").display(),
                routes = routes.join(", "),
            );
            let file = own.join("nats.conf");
            std::fs::write(&file, config).unwrap();
            let log = std::fs::File::create(own.join("nats.log")).unwrap();
            let child = Command::new(binary)
                .arg("-c")
                .arg(&file)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(log)
                .spawn()
                .expect("nats-server runs");
            nodes.push(Some(child));
        }
        let cluster = NatsCluster {
            nodes,
            mqtt_ports: ports.iter().map(|p| p[2]).collect(),
            dir: dir.to_owned(),
        };
        cluster.settled().await;
        cluster
    }

    /// Waits until a retained message published on the first node that is up is read on
    /// every node that is up: after a node died, the others have elected new JetStream leaders
    /// (a few seconds, in which they may drop MQTT clients).
    pub async fn settled(&self) {
        let settle = async {
            while !self.round_trips().await {
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        };
        tokio::time::timeout(SETTLE_WITHIN, settle)
            .await
            .expect("the NATS cluster serves MQTT on every node that is up");
    }

    /// The MQTT address of node `i`.
    pub fn address(&self, i: usize) -> BrokerAddress {
        BrokerAddress::parse(&format!("mqtt://127.0.0.1:{}", self.mqtt_ports[i])).unwrap()
    }

    /// Node `i` and then the others, as a gateway's `broker` and `failover`.
    pub fn starting_at(&self, i: usize) -> (String, Vec<String>) {
        let n = self.mqtt_ports.len();
        let first = self.address(i).to_string();
        let rest = (1..n)
            .map(|k| self.address((i + k) % n).to_string())
            .collect();
        (first, rest)
    }

    /// The nodes' processes that are up.
    pub fn pids(&self) -> Vec<u32> {
        self.nodes.iter().flatten().map(Child::id).collect()
    }

    /// Kills node `i` with SIGKILL, as a crash would.
    pub fn kill(&mut self, i: usize) {
        if let Some(mut child) = self.nodes[i].take() {
            child.kill().ok();
            child.wait().ok();
        }
    }

    /// Whether a retained message published on the first node that is up is read back on
    /// every node that is up, each within a few seconds.
    async fn round_trips(&self) -> bool {
        let up: Vec<usize> = (0..self.nodes.len())
            .filter(|&i| self.nodes[i].is_some())
            .collect();
        let Some(&first) = up.first() else {
            return false;
        };
        let topic = format!("ddr/ready/{}", rand::random::<u32>());
        let end = CancellationToken::new();
        let publisher = mqtt(&self.address(first)).session("ready-pub", Vec::new(), end.clone());
        let wait = Duration::from_secs(3);
        let mut connected = publisher.connected.clone();
        if tokio::time::timeout(wait, connected.wait_for(|c| *c))
            .await
            .is_err()
        {
            end.cancel();
            return false;
        }
        let mut publisher = publisher;
        let acked = publisher.publisher.publish_reliably(&topic, "ready", true)
            && publisher.acknowledged_by(1, wait).await;
        let mut ok = acked;
        for &i in &up {
            if !ok {
                break;
            }
            let mut reader =
                mqtt(&self.address(i)).session("ready-sub", vec![topic.clone()], end.clone());
            ok = matches!(
                tokio::time::timeout(wait, reader.messages.recv()).await,
                Ok(Some(message)) if &message.payload[..] == b"ready"
            );
        }
        end.cancel();
        ok
    }
}

fn mqtt(address: &BrokerAddress) -> Mqtt {
    Mqtt::new(&MqttConfig::default(), address.clone()).unwrap()
}

impl Drop for NatsCluster {
    fn drop(&mut self) {
        for i in 0..self.nodes.len() {
            self.kill(i);
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}
