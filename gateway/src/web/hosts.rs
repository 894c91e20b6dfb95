//! The `Host` a request names must be one the gateway is reached by. A page on a site whose
//! name an attacker makes resolve to the gateway's address (DNS rebinding) runs in a browser
//! on the gateway's own machine or network and would talk to it as its own origin; its
//! requests still name the attacker's host, so refusing unknown hosts stops it.
//!
//! Allowed: any IP address literal (a rebound page has a name, never an address: that is the
//! attack), `localhost` and names under `.localhost` (which resolve only to loopback), and the
//! configured `[web] allowed_hosts`. A request naming none (HTTP/1.0 without `Host`) is not a
//! browser's and passes; everything else is answered 421.

use super::config::WebConfig;
use axum::extract::Request;
use axum::http::{header, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::net::IpAddr;
use std::sync::Arc;

/// The host names allowed besides addresses and loopback names, lower case.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub(crate) struct Hosts {
    names: Vec<String>,
}

impl Hosts {
    pub(crate) fn new(config: &WebConfig) -> Hosts {
        Hosts {
            names: config
                .allowed_hosts
                .iter()
                .map(|h| h.trim_end_matches('.').to_ascii_lowercase())
                .collect(),
        }
    }

    /// Whether `authority` (`host`, `host:port`, `[v6]:port`) names the gateway.
    pub(crate) fn allows(&self, authority: &str) -> bool {
        let host = match authority.strip_prefix('[') {
            // [v6] or [v6]:port
            Some(v6) => match v6.split_once(']') {
                Some((inner, rest)) if rest.is_empty() || rest.starts_with(':') => {
                    return inner.parse::<std::net::Ipv6Addr>().is_ok();
                }
                _ => return false,
            },
            None => match authority.rsplit_once(':') {
                Some((host, port)) if port.bytes().all(|b| b.is_ascii_digit()) => host,
                Some(_) => return false,
                None => authority,
            },
        };
        if host.parse::<IpAddr>().is_ok() {
            return true;
        }
        let host = host.trim_end_matches('.').to_ascii_lowercase();
        host == "localhost" || host.ends_with(".localhost") || self.names.contains(&host)
    }
}

/// The authority a request names: HTTP/2's `:authority`, else the `Host` header.
fn authority(request: &Request) -> Option<&str> {
    match request.uri().authority() {
        Some(authority) => Some(authority.as_str()),
        None => request
            .headers()
            .get(header::HOST)
            .map(|value| value.to_str().unwrap_or("\u{0}")),
    }
}

/// Refuses, with 421, a request naming a host that is not the gateway's.
pub(crate) async fn check(hosts: Arc<Hosts>, request: Request, next: Next) -> Response {
    match authority(&request) {
        Some(named) if !hosts.allows(named) => {
            tracing::debug!(host = %named.escape_debug(), "refused a request for another host");
            (StatusCode::MISDIRECTED_REQUEST, "unknown host").into_response()
        }
        _ => next.run(request).await,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dns_rebinding_hosts_are_refused_and_the_gateway_s_own_pass() {
        let hosts = Hosts::new(&WebConfig {
            allowed_hosts: vec!["ddr.home.example".into()],
            ..WebConfig::default()
        });
        for good in [
            "127.0.0.1:8080",
            "127.0.0.1",
            "192.168.1.20:8080",
            "[::1]:8080",
            "[::1]",
            "localhost:8080",
            "LOCALHOST",
            "app.localhost:8080",
            "ddr.home.example",
            "DDR.home.example.:8080",
        ] {
            assert!(hosts.allows(good), "{good}");
        }
        for bad in [
            "evil.example",
            "evil.example:8080",
            "127.0.0.1.evil.example",
            "localhost.evil.example",
            "ddr.home.example.evil",
            "[::1",
            "[evil]:80",
            "host:port",
            "",
            "\u{0}",
        ] {
            assert!(!hosts.allows(bad), "{bad}");
        }
    }
}
