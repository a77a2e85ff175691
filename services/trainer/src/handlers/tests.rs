use std::collections::BTreeSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Mutex};
use std::time::{Duration, Instant};

use skillspring_proto::link::decode_payload;

use super::*;
use crate::store::Store;
use crate::testing::{planar_demo, temp_dir};

/// How long a test waits for something that must happen (a bound on the test, not a
/// timing asserted: the write it races stays held until the test releases it).
const BOUND: Duration = Duration::from_secs(10);

pub(super) fn context(store: Store) -> Arc<Context> {
    let store = Arc::new(SharedStore::new(store));
    let (tx, _rx) = tokio::sync::mpsc::unbounded_channel();
    let limits = Limits::default();
    Arc::new(Context {
        keys: Keys::new("skill").unwrap(),
        jobs: Jobs::new(Arc::clone(&store), tx),
        store,
        limits,
        trash_seconds: 60,
        in_flight: Arc::new(Semaphore::new(limits.max_queries_in_flight)),
    })
}

/// A 2-D demo of 20 samples in one frame, told apart by `x0`.
fn upload(x0: f64, request_id: u64) -> DemoUpload {
    let demo = planar_demo((0..20).map(|i| vec![x0, f64::from(i) * 0.1]).collect());
    DemoUpload {
        dt: 0.01,
        frame_names: vec!["start".into()],
        demo: WireDemo::from_demo(&demo).unwrap(),
        request_id,
    }
}

pub(super) fn answer<M: Message>(reply: Reply) -> M {
    match reply {
        Ok((bytes, enc)) => decode_payload(Some(&enc), Some(&bytes)).unwrap(),
        Err(e) => panic!("refused: {e:?}"),
    }
}

fn ids(ctx: &Context, skill: &str) -> Vec<u64> {
    answer::<DemoList>(list_demos(ctx, skill))
        .demos
        .iter()
        .map(|d| d.id)
        .collect()
}

/// An add on its own thread; its reply comes on the channel.
fn add_in_background(
    ctx: &Arc<Context>,
    x0: f64,
    request_id: u64,
) -> (mpsc::Receiver<Reply>, std::thread::JoinHandle<()>) {
    let (tx, rx) = mpsc::channel();
    let ctx = Arc::clone(ctx);
    let thread = std::thread::spawn(move || {
        let _ = tx.send(add_demo(&ctx, "reach", upload(x0, request_id)));
    });
    (rx, thread)
}

#[test]
fn lists_gets_and_other_adds_answer_while_an_add_is_held_in_its_write() {
    let dir = temp_dir("held-write");
    let (mut store, _) = Store::open(&dir).unwrap();
    // The first demo whose file is written after arming is held until released.
    let armed = Arc::new(AtomicBool::new(false));
    let (entered_tx, entered) = mpsc::channel();
    let (release, release_rx) = mpsc::channel::<()>();
    let release_rx = Mutex::new(release_rx);
    let hook_armed = Arc::clone(&armed);
    store.set_write_hook(move |path| {
        if hook_armed.swap(false, Ordering::SeqCst) {
            let _ = entered_tx.send(path.to_path_buf());
            let _ = release_rx.lock().unwrap().recv_timeout(BOUND * 3);
        }
    });
    let ctx = context(store);
    assert_eq!(
        answer::<DemoAdded>(add_demo(&ctx, "reach", upload(1.0, 0))).id,
        1
    );

    armed.store(true, Ordering::SeqCst);
    let held_at = Instant::now();
    let (held, held_thread) = add_in_background(&ctx, 2.0, 5);
    let path = entered
        .recv_timeout(BOUND)
        .expect("the add reaches its write");
    assert!(path.ends_with("reach/demos/2.json"), "{}", path.display());

    // Reads answer while demo 2 is being written, and do not see it.
    let start = Instant::now();
    let (tx, listed) = mpsc::channel();
    let c = Arc::clone(&ctx);
    std::thread::spawn(move || {
        let _ = tx.send((
            ids(&c, "reach"),
            get_demo(&c, "reach", 1),
            get_demo(&c, "reach", 2),
        ));
    });
    let (during, got, pending) = listed
        .recv_timeout(BOUND)
        .expect("list and get answer while an add is held in its write");
    println!(
        "list and two gets answered in {:?} while demo 2's write was held",
        start.elapsed()
    );
    assert_eq!(during, [1], "a demo being written is not listed");
    assert_eq!(answer::<DemoUpload>(got).demo.samples, 20);
    let not_yet = pending.expect_err("a demo being written is not served");
    assert_eq!(not_yet.code, ErrorCode::NotFound, "{not_yet:?}");

    // Another add goes past the held one (id 3); a retry of the held one waits for it.
    let start = Instant::now();
    let (other, other_thread) = add_in_background(&ctx, 3.0, 6);
    let other = other.recv_timeout(BOUND).expect("another add is not held");
    println!("another add stored in {:?} meanwhile", start.elapsed());
    assert_eq!(answer::<DemoAdded>(other).id, 3);
    other_thread.join().unwrap();
    let (retry, retry_thread) = add_in_background(&ctx, 2.0, 5);
    assert!(
        retry.recv_timeout(Duration::from_millis(300)).is_err(),
        "a retry of the add being written is not answered before it is stored"
    );
    assert!(held.try_recv().is_err(), "still held");
    assert_eq!(ids(&ctx, "reach"), [1, 3]);

    release.send(()).unwrap();
    let first = answer::<DemoAdded>(held.recv_timeout(BOUND).unwrap());
    let again = answer::<DemoAdded>(retry.recv_timeout(BOUND).unwrap());
    println!("the held add answered after {:?}", held_at.elapsed());
    assert_eq!(
        (first.id, again.id),
        (2, 2),
        "stored once, the retry answered with its id"
    );
    held_thread.join().unwrap();
    retry_thread.join().unwrap();
    assert_eq!(ids(&ctx, "reach"), [1, 2, 3]);
    drop(ctx);

    let (store, anomalies) = Store::open(&dir).unwrap();
    assert!(anomalies.is_empty(), "{anomalies:?}");
    let reach = &store.skills["reach"];
    assert_eq!(reach.demos.keys().copied().collect::<Vec<_>>(), [1, 2, 3]);
    assert_eq!(reach.demos[&2].x[0][0], 2.0);
    drop(store);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn concurrent_adds_store_every_demo_exactly_once() {
    let dir = temp_dir("concurrent");
    let (store, _) = Store::open(&dir).unwrap();
    let ctx = context(store);
    // A new skill: the first demos race on writing its skill.json. Request ids 1..=10 are
    // each sent by every thread; request id 0 is a new demo each time.
    let (threads, each) = (4, 10);
    let start = Instant::now();
    let workers: Vec<_> = (0..threads)
        .map(|t| {
            let ctx = Arc::clone(&ctx);
            std::thread::spawn(move || {
                let mut replies = Vec::new();
                for i in 1..=each {
                    let r = answer::<DemoAdded>(add_demo(&ctx, "reach", upload(i as f64, i)));
                    let fresh = 100.0 * (t + 1) as f64 + i as f64;
                    let n = answer::<DemoAdded>(add_demo(&ctx, "reach", upload(fresh, 0)));
                    replies.push((i, r.id, n.id));
                }
                replies
            })
        })
        .collect();
    let replies: Vec<Vec<(u64, u64, u64)>> =
        workers.into_iter().map(|w| w.join().unwrap()).collect();
    println!(
        "{} adds from {threads} threads in {:?}",
        2 * threads * each as usize,
        start.elapsed()
    );
    let expected = each as usize + threads * each as usize;
    let mut fresh = BTreeSet::new();
    for (i, r, _) in &replies[0] {
        for other in &replies[1..] {
            let same = other.iter().find(|(j, _, _)| j == i).unwrap();
            assert_eq!(same.1, *r, "request {i} answered with one id");
        }
    }
    for (_, _, n) in replies.iter().flatten() {
        assert!(fresh.insert(*n), "id {n} given twice");
    }
    let by_request: BTreeSet<u64> = replies[0].iter().map(|(_, r, _)| *r).collect();
    assert!(by_request.is_disjoint(&fresh));
    let listed = ids(&ctx, "reach");
    assert_eq!(
        listed,
        (1..=expected as u64).collect::<Vec<_>>(),
        "every id once, no gap"
    );
    drop(ctx);

    let (store, anomalies) = Store::open(&dir).unwrap();
    assert!(anomalies.is_empty(), "{anomalies:?}");
    let reach = &store.skills["reach"];
    assert_eq!(reach.demos.len(), expected);
    for (i, r, _) in &replies[0] {
        assert_eq!(reach.demos[r].x[0][0], *i as f64, "request {i}'s demo");
    }
    drop(store);
    std::fs::remove_dir_all(&dir).unwrap();
}
