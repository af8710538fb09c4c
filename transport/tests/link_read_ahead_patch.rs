//! The patched zenoh-link-tcp and zenoh-link-unixsock_stream (vendor/*/PATCH.md) are the ones in
//! the build, and their read-ahead buffers hand the transport every byte once, in order,
//! whatever the sizes of the batches and however many of them one socket read picks up. A byte
//! lost, repeated or moved shows as a message out of place, short or changed.

use std::sync::mpsc;
use std::time::Duration;

use transport::zenoh::qos::CongestionControl;
use transport::zenoh::Wait;
use transport::{open_session, ZenohArgs};

/// Names the constant only the patched copy has: without the patch this file does not compile.
#[test]
fn the_patched_zenoh_link_tcp_is_in_the_build() {
    const { assert!(zenoh_link_tcp::LFC_TCP_READ_AHEAD_BYTES >= 1024) };
}

#[test]
fn the_patched_zenoh_link_unixsock_stream_is_in_the_build() {
    const { assert!(zenoh_link_unixsock_stream::LFC_UNIXSOCK_READ_AHEAD_BYTES >= 1024) };
}

fn free_port() -> u16 {
    transport::free_loopback_port().expect("a free loopback port")
}

/// A payload whose every byte depends on its index and position, so that a byte read twice,
/// skipped or taken from the wrong place in the buffer shows.
fn payload(index: usize, len: usize) -> Vec<u8> {
    (0..len)
        .map(|i| (i.wrapping_mul(31) ^ index.wrapping_mul(131)) as u8)
        .collect()
}

/// Sizes around the read-ahead's capacity (where `read_exact` switches between copying out of
/// the buffer and reading straight into the transport's), tiny ones that Zenoh batches many to
/// a batch, and ones larger than a batch (fragmented by Zenoh).
fn sizes(capacity: usize) -> Vec<usize> {
    vec![
        1,
        2,
        3,
        17,
        100,
        1_500,
        capacity - 3,
        capacity - 2,
        capacity - 1,
        capacity,
        capacity + 1,
        2 * capacity + 5,
        65_000,
        65_536,
        200_000,
    ]
}

#[test]
fn every_byte_arrives_once_and_in_order_through_the_tcp_read_ahead() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    every_byte_arrives_once_and_in_order(&endpoint, zenoh_link_tcp::LFC_TCP_READ_AHEAD_BYTES);
}

#[test]
fn every_byte_arrives_once_and_in_order_through_the_unix_socket_read_ahead() {
    let path = std::env::temp_dir().join(format!("lfc-read-ahead-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&path);
    // Removed when the test ends, also when it fails.
    let dir = transport::SocketDir::create(&path).expect("a socket directory");
    every_byte_arrives_once_and_in_order(
        &dir.endpoint("listener"),
        zenoh_link_unixsock_stream::LFC_UNIXSOCK_READ_AHEAD_BYTES,
    );
}

fn every_byte_arrives_once_and_in_order(endpoint: &str, capacity: usize) {
    const ROUNDS: usize = 40;
    let sizes = sizes(capacity);
    let total = ROUNDS * sizes.len();

    let listener = open_session(&ZenohArgs {
        listen: vec![endpoint.to_string()],
        ..Default::default()
    })
    .expect("listening session opens");
    let dialer = open_session(&ZenohArgs {
        connect: vec![endpoint.to_string()],
        ..Default::default()
    })
    .expect("dialing session opens");

    let (received_tx, received_rx) = mpsc::channel::<Vec<u8>>();
    let _subscriber = listener
        .declare_subscriber("lfc-test/read-ahead")
        .callback(move |sample| {
            let _ = received_tx.send(sample.payload().to_bytes().into_owned());
        })
        .wait()
        .expect("subscriber declared");

    // Not express: Zenoh packs the small messages several to a batch, and the burst leaves
    // several batches queued in the socket for one read to pick up.
    let publisher = dialer
        .declare_publisher("lfc-test/read-ahead")
        .congestion_control(CongestionControl::Block)
        .wait()
        .expect("publisher declared");
    // A put before the subscriber's declaration has reached the dialer would be dropped.
    transport::wait_for_subscribers(&publisher, Duration::from_secs(60))
        .expect("the subscriber is reachable within 60 s");

    for round in 0..ROUNDS {
        for (k, &len) in sizes.iter().enumerate() {
            publisher
                .put(payload(round * sizes.len() + k, len))
                .wait()
                .expect("put");
        }
    }

    for index in 0..total {
        let got = received_rx
            .recv_timeout(Duration::from_secs(60))
            .unwrap_or_else(|_| panic!("message {index} of {total} arrives within 60 s"));
        let len = sizes[index % sizes.len()];
        assert_eq!(got.len(), len, "message {index} has its length");
        assert!(
            got == payload(index, len),
            "message {index} ({len} bytes) arrives intact and in order"
        );
    }
}
