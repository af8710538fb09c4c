//! The patched zenoh-sync (vendor/zenoh-sync/PATCH.md) is the one in the build, and its
//! `LifoQueue`, which now notifies only threads that wait, still wakes every waiter.

use std::sync::{mpsc, Arc};
use std::thread;
use std::time::Duration;

use zenoh_sync::{LifoQueue, RecyclingObjectPool};

/// Names the constant only the patched copy has: without the patch this file does not compile.
#[test]
fn the_patched_zenoh_sync_is_in_the_build() {
    const { assert!(zenoh_sync::LFC_LIFO_QUEUE_NOTIFIES_ONLY_WAITERS) };
}

/// A consumer blocked in `pull` on an empty queue and a producer blocked in `push` on a full one
/// both have to be woken: a lost notification would leave one of them waiting for ever, which
/// the bounded wait turns into a failure instead of a hung test.
#[test]
fn blocked_pushers_and_pullers_are_woken() {
    const ITEMS: u64 = 20_000;
    // Capacity 1: nearly every push finds the queue full and nearly every pull finds it empty,
    // so both sides block and are woken again and again.
    let queue = Arc::new(LifoQueue::<u64>::new(1));
    let (done_tx, done_rx) = mpsc::channel();

    let producer = {
        let queue = Arc::clone(&queue);
        thread::spawn(move || {
            for item in 0..ITEMS {
                queue.push(item);
            }
        })
    };
    let consumer = {
        let queue = Arc::clone(&queue);
        thread::spawn(move || {
            let mut sum = 0u64;
            for _ in 0..ITEMS {
                sum += queue.pull();
            }
            done_tx.send(sum).expect("the test waits for the sum");
        })
    };

    let sum = done_rx
        .recv_timeout(Duration::from_secs(60))
        .expect("producer and consumer finished (a lost wake-up leaves one blocked)");
    assert_eq!(
        sum,
        ITEMS * (ITEMS - 1) / 2,
        "every item pulled exactly once"
    );
    producer.join().expect("producer thread");
    consumer.join().expect("consumer thread");
    assert!(queue.try_pull().is_none(), "nothing left behind");
}

/// Zenoh's use of the queue: buffers taken without blocking and returned when dropped.
#[test]
fn the_buffer_pool_recycles_what_it_lends() {
    let pool = RecyclingObjectPool::new(2, || vec![0u8; 16].into_boxed_slice());
    let first = pool.try_take().expect("a pooled buffer");
    let second = pool.try_take().expect("a second pooled buffer");
    assert!(pool.try_take().is_none(), "the pool holds two");
    drop(first);
    assert!(
        pool.try_take().is_some(),
        "a dropped buffer goes back to the pool"
    );
    drop(second);
}
