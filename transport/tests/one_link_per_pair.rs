//! The default session configuration gives every pair of peers exactly one TCP connection.
//!
//! Like a run: one session listens (the coordinator), the others listen on their own ports and
//! connect to it, and gossip tells them about each other. With Zenoh's default autoconnect
//! strategy both peers of a pair dial each other and many pairs keep two connections; the
//! configuration from `transport::build_config` lets only one side dial.

use std::collections::HashSet;
use std::time::{Duration, Instant};

use transport::zenoh::Wait;
use transport::{open_session, ZenohArgs};

const SESSIONS: usize = 6;

fn free_port() -> u16 {
    transport::free_loopback_port().expect("a free loopback port")
}

/// Established IPv4 connections whose local end is 127.0.0.1:<one of `ports`>, i.e. the
/// accepted side of every connection made to one of these listeners.
fn accepted_connections(ports: &HashSet<u16>) -> usize {
    let table = std::fs::read_to_string("/proc/net/tcp").expect("/proc/net/tcp is readable");
    table
        .lines()
        .skip(1)
        .filter(|line| {
            let fields: Vec<&str> = line.split_whitespace().collect();
            let (Some(local), Some(state)) = (fields.get(1), fields.get(3)) else {
                return false;
            };
            let Some((address, port)) = local.split_once(':') else {
                return false;
            };
            // 0100007F is 127.0.0.1 in the kernel's byte order; state 01 is ESTABLISHED.
            address == "0100007F"
                && *state == "01"
                && u16::from_str_radix(port, 16).is_ok_and(|p| ports.contains(&p))
        })
        .count()
}

/// A session listening on a port that was free a moment ago, connecting to `connect`. The
/// sessions already open dial each other while this one starts, and a dial's ephemeral local
/// port could be the very port just picked (CI, 2026-12-20: "Address already in use"). Ports
/// are now picked below the ephemeral range, which dials never use; the retry on a new port
/// stays for another process's explicit bind.
fn open_listening(connect: &[String]) -> (u16, transport::zenoh::Session) {
    const ATTEMPTS: usize = 10;
    for attempt in 1..=ATTEMPTS {
        let port = free_port();
        let args = ZenohArgs {
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            connect: connect.to_vec(),
            ..Default::default()
        };
        match open_session(&args) {
            Ok(session) => return (port, session),
            Err(e) if attempt < ATTEMPTS && format!("{e:?}").contains("Address already in use") => {
                continue
            }
            Err(e) => panic!("session opens (attempt {attempt}, port {port}): {e:?}"),
        }
    }
    unreachable!("the last attempt returns or panics")
}

#[test]
fn every_pair_of_peers_shares_exactly_one_connection() {
    let (hub_port, hub_session) = open_listening(&[]);
    let hub = format!("tcp/127.0.0.1:{hub_port}");
    let mut ports = vec![hub_port];
    let mut sessions = vec![hub_session];
    for _ in 1..SESSIONS {
        let (port, session) = open_listening(std::slice::from_ref(&hub));
        ports.push(port);
        sessions.push(session);
    }

    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let peers: Vec<usize> = sessions
            .iter()
            .map(|s| s.info().peers_zid().wait().count())
            .collect();
        if peers.iter().all(|&p| p == SESSIONS - 1) {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the {SESSIONS} sessions did not all see each other within 30 s: peers per session {peers:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }

    let listening: HashSet<u16> = ports.iter().copied().collect();
    let connections = accepted_connections(&listening);
    for s in sessions {
        transport::close_session(s);
    }
    assert_eq!(
        connections,
        SESSIONS * (SESSIONS - 1) / 2,
        "{SESSIONS} peers in a full mesh need {} connections, one per pair",
        SESSIONS * (SESSIONS - 1) / 2
    );
}
