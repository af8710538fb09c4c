//! Mesh formation: two sessions that each connect only to a third, listening session exchange
//! messages directly (gossip scouting), and keep doing so once the third session is gone.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use transport::ZenohArgs;
use zenoh::Wait;

fn free_port() -> u16 {
    transport::free_loopback_port().expect("a free loopback port")
}

fn wait_for(
    rx: &mpsc::Receiver<Vec<u8>>,
    publisher: &zenoh::pubsub::Publisher<'_>,
    what: &[u8],
    timeout: Duration,
) -> bool {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        publisher.put(what.to_vec()).wait().unwrap();
        if let Ok(got) = rx.recv_timeout(Duration::from_millis(50)) {
            if got == what {
                return true;
            }
        }
    }
    false
}

#[test]
fn peers_connecting_to_a_third_session_reach_each_other() {
    let port = free_port();
    let hub = transport::open_session(&ZenohArgs {
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        ..Default::default()
    })
    .unwrap();
    let spoke = ZenohArgs::connecting_to(format!("tcp/127.0.0.1:{port}"));
    let b = transport::open_session(&spoke).unwrap();
    let c = transport::open_session(&spoke).unwrap();

    let (tx, rx) = mpsc::channel();
    let tx = std::sync::Mutex::new(tx);
    let _sub = b
        .declare_subscriber("lfc/meshtest/area/1/meas")
        .callback(move |s| {
            let _ = tx.lock().unwrap().send(s.payload().to_bytes().into_owned());
        })
        .wait()
        .unwrap();
    let publisher = c
        .declare_publisher("lfc/meshtest/area/1/meas")
        .wait()
        .unwrap();

    assert!(
        wait_for(&rx, &publisher, b"first", Duration::from_secs(15)),
        "no message from c to b through the mesh"
    );
    // The hub does not route between peers (peer_to_peer routing); prove the b-c link is
    // direct by closing the hub.
    hub.close().wait().unwrap();
    drop(hub);
    // Once close() returned no message can pass through the hub, and wait_for matches the new
    // payload only (old "first"s still queued are skipped).
    assert!(
        wait_for(&rx, &publisher, b"second", Duration::from_secs(5)),
        "b and c lost each other when the hub closed: no direct link"
    );
    c.close().wait().unwrap();
    b.close().wait().unwrap();
}
