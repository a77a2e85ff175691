use std::io::Write;
use std::process::Command;

use skillspring_proto::{InputKind, InputSpec, ModelInfo, TrainingSettings};

use super::models::write_model;
use super::*;
use crate::testing::{planar_demo, temp_dir};

/// A process forked while a file is open shares it until it execs, so its flock is still
/// held and, if removed, its space not freed: the tests that fork (`mount`) must not run
/// while another drops and reopens a store. The store tests run one at a time.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    SERIAL
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// One test's data directory, removed when dropped: after the stores opened on it, which
/// are declared after it. The store tests run one at a time (`serial`).
struct Scratch {
    dir: PathBuf,
    _serial: std::sync::MutexGuard<'static, ()>,
}

impl Scratch {
    fn new(test: &str) -> Scratch {
        let serial = serial();
        Scratch {
            dir: temp_dir(test),
            _serial: serial,
        }
    }

    /// Where the demos of "reach" are stored.
    fn demos(&self) -> PathBuf {
        self.dir.join("skills/reach/demos")
    }

    /// Where the models of "reach" are stored.
    fn models(&self) -> PathBuf {
        self.dir.join("skills/reach/models")
    }

    /// A new directory and the store opened on it.
    fn open(test: &str) -> (Scratch, Store) {
        let dir = Scratch::new(test);
        let (store, _) = open(&dir);
        (dir, store)
    }
}

impl std::ops::Deref for Scratch {
    type Target = Path;

    fn deref(&self) -> &Path {
        &self.dir
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.dir);
    }
}

fn meta() -> SkillMeta {
    SkillMeta {
        dt: 0.01,
        frame_names: vec!["start".into()],
        dim: 2,
        input_dim: 1,
    }
}

/// A two-sample 2-D demo, told apart by `x0` (a few hundred bytes: one page on disk).
fn demo(x0: f64) -> Demo {
    planar_demo(vec![vec![x0, 0.0], vec![x0, 1.0]])
}

fn model(log_likelihood: f64) -> ModelFile {
    ModelFile {
        mu_q: None,
        priors: vec![1.0],
        mu: vec![vec![vec![0.0; 3]]],
        sigma: vec![vec![vec![
            vec![1.0, 0.0, 0.0],
            vec![0.0, 1.0, 0.0],
            vec![0.0, 0.0, 1.0],
        ]]],
        info: ModelInfo {
            frame_names: vec!["start".into()],
            kp: 100.0,
            kv: 20.0,
            input: InputSpec {
                kind: InputKind::Time,
                dim: 1,
                phase_alpha: 1.0,
                phase_tau: 1.0,
                min: Vec::new(),
                max: Vec::new(),
            },
            dt: 0.01,
            steps: 2,
            log_likelihood,
            iterations: 1,
            log_likelihood_history: vec![log_likelihood],
            settings: TrainingSettings::with_components(1),
        },
    }
}

fn open(dir: &Path) -> (Store, Vec<Anomaly>) {
    let (store, anomalies) = Store::open(dir).unwrap();
    for a in &anomalies {
        println!("anomaly: {a}");
    }
    (store, anomalies)
}

/// Opens the store in `dir`, which loading finds nothing wrong with.
fn open_clean(dir: &Path) -> Store {
    let (store, anomalies) = open(dir);
    assert!(anomalies.is_empty(), "{anomalies:?}");
    store
}

/// Adds to "reach" a model of log-likelihood -v, stored as version v.
fn add_model(store: &mut Store, v: u64) {
    assert_eq!(store.add_model("reach", model(-(v as f64))).unwrap(), v);
}

/// `add_model` for each v of `versions`.
fn add_models(store: &mut Store, versions: std::ops::RangeInclusive<u64>) {
    for v in versions {
        add_model(store, v);
    }
}

/// Version v of "reach" is served as `add_model` stored it.
fn assert_model(store: &mut Store, v: u64) {
    let served = store.model("reach", Some(v)).unwrap();
    assert_eq!(served, Some((v, model(-(v as f64)))), "version {v}");
}

/// What each skill holds of its models: the latest, the versions, the last version given.
type ModelsHeld = Vec<(String, Option<(u64, ModelFile)>, BTreeSet<u64>, u64)>;

fn models_held(store: &Store) -> ModelsHeld {
    let held = store.skills.iter().map(|(name, s)| {
        let versions = s.model_versions.clone();
        (
            name.clone(),
            s.latest_model.clone(),
            versions,
            s.last_version,
        )
    });
    held.collect()
}

fn add(store: &mut Store, skill: &str, x0: f64, request_id: u64) -> Added {
    store
        .add_demo(skill, &meta(), demo(x0), request_id)
        .unwrap()
}

/// The names in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    names.sort();
    names
}

#[test]
fn a_second_trainer_on_the_directory_is_refused_with_the_holders_pid() {
    let (dir, _store) = Scratch::open("locked");
    let err = Store::open(&dir).unwrap_err();
    println!("second open: {err}");
    let pid = std::process::id();
    assert!(
        matches!(err, StoreError::Locked { pid: Some(p), .. } if p == pid),
        "{err:?}"
    );
    let message = err.to_string();
    for part in [
        format!("`{}` is in use by another trainer", dir.display()),
        format!("pid {pid}"),
        format!("lock file {}", dir.join("lock").display()),
        "choose another --data-dir".to_string(),
    ] {
        assert!(message.contains(&part), "{message:?} lacks {part:?}");
    }
    assert!(!err.is_unavailable());
}

#[test]
fn a_lock_file_left_by_a_closed_store_does_not_block() {
    let (dir, mut store) = Scratch::open("stale-lock");
    assert_eq!(add(&mut store, "reach", 1.0, 0), Added::Stored(1));
    drop(store);
    // As a dead trainer with a longer pid would leave it: the kernel released its flock.
    fs::write(dir.join("lock"), "4194304999\n").unwrap();
    let store = open_clean(&dir);
    assert_eq!(store.skills["reach"].demos[&1], demo(1.0));
    assert_eq!(
        fs::read_to_string(dir.join("lock")).unwrap(),
        format!("{}\n", std::process::id()),
        "the lock file names its new holder"
    );
}

#[test]
fn tombstones_and_corrupt_demos_keep_their_ids_taken() {
    let (dir, mut store) = Scratch::open("demo-ids");
    assert_eq!(add(&mut store, "reach", 1.0, 0), Added::Stored(1));
    assert_eq!(add(&mut store, "reach", 2.0, 0), Added::Stored(2));
    assert!(store.delete_demo("reach", 2, 1000).unwrap());
    drop(store);

    // The tombstone of 2 is the highest file.
    let (mut store, _) = open(&dir);
    assert_eq!(store.skills["reach"].last_id, 2);
    assert_eq!(add(&mut store, "reach", 3.0, 0), Added::Stored(3));
    drop(store);

    fs::write(dir.demos().join("3.json"), b"{\"x\": [[1, 2").unwrap();
    let (store, anomalies) = open(&dir);
    assert!(
        matches!(&anomalies[..], [Anomaly::Corrupt { path, set_aside, .. }]
            if *path == dir.demos().join("3.json") && *set_aside == dir.demos().join("3.json.corrupt")),
        "{anomalies:?}"
    );
    assert_eq!(
        names(&dir.demos()),
        ["1.json", "2.trash-1000", "3.json.corrupt"]
    );
    drop(store);

    // Now only the `.corrupt` file holds 3, and it is not reported again.
    let mut store = open_clean(&dir);
    assert_eq!(store.skills["reach"].demos.keys().collect::<Vec<_>>(), [&1]);
    assert_eq!(add(&mut store, "reach", 4.0, 0), Added::Stored(4));
}

#[test]
fn a_deleted_demo_is_restorable_until_its_trash_time_and_purged_after() {
    let (dir, mut store) = Scratch::open("trash");
    for x0 in [1.0, 2.0, 3.0] {
        add(&mut store, "reach", x0, 0);
    }
    // A clock of our own: a week of trash, from an arbitrary start.
    let (t0, trash) = (1_700_000_000, 7 * 86_400);
    assert!(store.delete_demo("reach", 1, t0).unwrap());
    assert!(store.delete_demo("reach", 2, t0).unwrap());
    assert!(
        !store.delete_demo("reach", 1, t0).unwrap(),
        "already deleted"
    );
    assert!(!store.skills["reach"].demos.contains_key(&1));
    let last_second = t0 + trash - 1;
    assert_eq!(
        store.restore_demo("reach", 1, last_second, trash).unwrap(),
        Restore::Restored { samples: 2 }
    );
    assert_eq!(store.skills["reach"].demos[&1], demo(1.0), "back as it was");
    let ask = |store: &mut Store, skill: &str, id| {
        store.restore_demo(skill, id, last_second, trash).unwrap()
    };
    assert_eq!(ask(&mut store, "reach", 1), Restore::NotDeleted);
    assert_eq!(ask(&mut store, "reach", 9), Restore::NeverDeleted);
    assert_eq!(ask(&mut store, "other", 1), Restore::NeverDeleted);
    drop(store);

    // The trash and its times survive a restart; the purge takes what is due only.
    let mut store = open_clean(&dir);
    assert_eq!(store.skills["reach"].trash, BTreeMap::from([(2, t0)]));
    assert_eq!(store.purge_trash(last_second, trash).unwrap(), []);
    assert_eq!(
        store.purge_trash(t0 + trash, trash).unwrap(),
        [("reach".to_string(), 2)]
    );
    assert_eq!(names(&dir.demos()), ["1.json", "2.purged", "3.json"]);
    assert_eq!(ask(&mut store, "reach", 2), Restore::Expired);
    // Past its time, a demo not purged yet is expired too (and purged then).
    assert!(store.delete_demo("reach", 3, t0).unwrap());
    assert_eq!(
        store.restore_demo("reach", 3, t0 + trash, trash).unwrap(),
        Restore::Expired
    );
    assert_eq!(names(&dir.demos()), ["1.json", "2.purged", "3.purged"]);
    // Purged ids stay taken, across a restart too.
    assert_eq!(add(&mut store, "reach", 4.0, 0), Added::Stored(4));
    drop(store);
    let (mut store, _) = open(&dir);
    assert_eq!(ask(&mut store, "reach", 3), Restore::Expired);
    assert_eq!(add(&mut store, "reach", 5.0, 0), Added::Stored(5));

    // A demo deleted by a trainer from before the trash is in the trash from loading.
    fs::rename(dir.demos().join("5.json"), dir.demos().join("5.deleted")).unwrap();
    store.skills.get_mut("reach").unwrap().demos.remove(&5);
    drop(store);
    let before = unix_now();
    let (mut store, _) = open(&dir);
    let at = store.skills["reach"].trash[&5];
    assert!(at >= before && at <= unix_now(), "deleted at loading: {at}");
    assert_eq!(
        store.restore_demo("reach", 5, at, trash).unwrap(),
        Restore::Restored { samples: 2 }
    );
}

#[test]
fn a_model_file_written_before_settings_had_smooth_loads_with_smoothing_off() {
    let (dir, mut store) = Scratch::open("model-without-smooth");
    add_model(&mut store, 1);
    drop(store);
    // The file as an older trainer wrote it: its settings have no `smooth` key.
    let path = dir.join("skills/reach/models/1.json");
    let mut json: serde_json::Value = serde_json::from_slice(&fs::read(&path).unwrap()).unwrap();
    let removed = json["settings"].as_object_mut().unwrap().remove("smooth");
    assert_eq!(
        removed,
        Some(serde_json::Value::Null),
        "written as null today"
    );
    fs::write(&path, serde_json::to_vec(&json).unwrap()).unwrap();
    let store = open_clean(&dir);
    let (version, loaded) = store.skills["reach"].latest_model.as_ref().unwrap();
    assert_eq!(*version, 1);
    assert_eq!(loaded.info.settings.smooth, None);
    assert_eq!(loaded, &model(-1.0));
}

#[test]
fn corrupt_models_keep_their_versions_taken() {
    let (dir, mut store) = Scratch::open("model-versions");
    add_model(&mut store, 1);
    add_model(&mut store, 2);
    drop(store);
    fs::write(dir.models().join("2.json"), b"{\"priors\": [").unwrap();
    let (store, anomalies) = open(&dir);
    assert_eq!(anomalies.len(), 1, "{anomalies:?}");
    drop(store);

    let mut store = open_clean(&dir);
    let reach = &store.skills["reach"];
    assert_eq!(reach.model_versions.iter().collect::<Vec<_>>(), [&1]);
    assert_eq!(
        reach.latest_model,
        Some((1, model(-1.0))),
        "the next valid one"
    );
    add_model(&mut store, 3);
    assert_eq!(names(&dir.models()), ["1.json", "2.json.corrupt", "3.json"]);
}

#[test]
fn only_the_latest_model_is_held_and_older_ones_are_read_from_disk() {
    let (_dir, mut store) = Scratch::open("latest-model");
    add_models(&mut store, 1..=50);
    let reach = &store.skills["reach"];
    assert_eq!(reach.latest_model, Some((50, model(-50.0))), "the one held");
    assert_eq!(reach.model_versions, (1..=50).collect::<BTreeSet<_>>());
    assert_eq!(reach.last_version, 50);

    assert_eq!(
        store.model("reach", Some(7)).unwrap(),
        Some((7, model(-7.0))),
        "read from disk"
    );
    assert_eq!(
        store.model("reach", None).unwrap(),
        Some((50, model(-50.0)))
    );
    assert_eq!(store.model("reach", Some(51)).unwrap(), None);
    assert_eq!(store.model("reach", Some(0)).unwrap(), None);
    assert_eq!(store.model("other", None).unwrap(), None);
    // Reading an old one does not keep it.
    assert_eq!(store.skills["reach"].latest_model.as_ref().unwrap().0, 50);
}

#[test]
fn an_old_model_gone_or_corrupt_after_start_is_an_error_not_a_panic() {
    let (dir, mut store) = Scratch::open("old-model-gone");
    add_models(&mut store, 1..=3);
    fs::remove_file(dir.models().join("1.json")).unwrap();
    fs::write(dir.models().join("2.json"), b"{\"priors\": [").unwrap();

    let err = store.model("reach", Some(1)).unwrap_err();
    println!("gone: {err}");
    assert!(
        matches!(&err, StoreError::ModelGone { version: 1, path } if *path == dir.models().join("1.json")),
        "{err:?}"
    );
    assert!(!err.is_unavailable());
    assert!(err.to_string().contains("is gone"), "{err}");

    let err = store.model("reach", Some(2)).unwrap_err();
    println!("corrupt: {err}");
    assert!(
        matches!(&err, StoreError::CorruptModel { version: 2, path, set_aside, .. }
            if *path == dir.models().join("2.json") && *set_aside == dir.models().join("2.json.corrupt")),
        "{err:?}"
    );
    assert!(!err.is_unavailable());
    assert!(err.to_string().contains("renamed to"), "{err}");
    assert_eq!(names(&dir.models()), ["2.json.corrupt", "3.json"]);

    // No longer listed; the latest is still served, and versions stay taken.
    assert_eq!(store.model("reach", Some(1)).unwrap(), None);
    assert_eq!(store.model("reach", Some(2)).unwrap(), None);
    let reach = &store.skills["reach"];
    assert_eq!(reach.model_versions.iter().collect::<Vec<_>>(), [&3]);
    assert_eq!(store.model("reach", None).unwrap(), Some((3, model(-3.0))));
    add_model(&mut store, 4);
    drop(store);
    let store = open_clean(&dir);
    assert_eq!(store.skills["reach"].last_version, 4);
}

#[test]
fn a_restart_gives_the_same_latest_model_and_versions() {
    let (dir, mut store) = Scratch::open("model-restart");
    add_models(&mut store, 1..=5);
    assert_eq!(store.add_model("other", model(-9.0)).unwrap(), 1);
    let before = models_held(&store);
    drop(store);

    let mut store = open_clean(&dir);
    let after = models_held(&store);
    assert_eq!(after, before);
    assert_model(&mut store, 2);
    add_model(&mut store, 6);
}

#[test]
fn models_written_at_once_take_their_own_versions_and_the_newest_stays_latest() {
    let (_dir, mut store) = Scratch::open("model-race");
    add_model(&mut store, 1);
    // Two writes reserved before either is published (as two writers without the lock).
    let (v2, p2) = store.reserve_model("reach");
    let (v3, p3) = store.reserve_model("reach");
    assert_eq!((v2, v3), (2, 3));
    assert_eq!(store.skills["reach"].latest_model.as_ref().unwrap().0, 1);
    let written = write_model(&p3, &model(-3.0));
    assert_eq!(
        store
            .publish_model("reach", 3, &p3, model(-3.0), written)
            .unwrap(),
        3
    );
    let written = write_model(&p2, &model(-2.0));
    assert_eq!(
        store
            .publish_model("reach", 2, &p2, model(-2.0), written)
            .unwrap(),
        2
    );
    let reach = &store.skills["reach"];
    assert_eq!(
        reach.latest_model,
        Some((3, model(-3.0))),
        "published late, 2 is not latest"
    );
    assert_eq!(
        reach.model_versions.iter().collect::<Vec<_>>(),
        [&1, &2, &3]
    );
    assert_model(&mut store, 2);
    add_model(&mut store, 4);
}

#[test]
fn loading_parses_only_the_newest_readable_model() {
    let (dir, mut store) = Scratch::open("model-load");
    add_models(&mut store, 1..=4);
    drop(store);
    // An old corrupt file is not read at start; a corrupt newest falls back to the next.
    fs::write(dir.models().join("1.json"), b"{\"priors\": [").unwrap();
    fs::write(dir.models().join("4.json"), b"{\"priors\": [").unwrap();
    // Not a name the store writes: it only keeps its version taken.
    fs::write(dir.models().join("07.json"), b"{}").unwrap();
    let (mut store, anomalies) = open(&dir);
    assert!(
        matches!(&anomalies[..], [Anomaly::Corrupt { path, set_aside, .. }]
            if *path == dir.models().join("4.json") && *set_aside == dir.models().join("4.json.corrupt")),
        "{anomalies:?}"
    );
    let reach = &store.skills["reach"];
    assert_eq!(reach.latest_model, Some((3, model(-3.0))));
    assert_eq!(
        reach.model_versions.iter().collect::<Vec<_>>(),
        [&1, &2, &3]
    );
    assert_eq!(reach.last_version, 7);
    assert!(
        dir.models().join("1.json").exists(),
        "not parsed, so not set aside"
    );
    assert!(matches!(
        store.model("reach", Some(1)),
        Err(StoreError::CorruptModel { version: 1, .. })
    ));
    assert_eq!(
        names(&dir.models()),
        [
            "07.json",
            "1.json.corrupt",
            "2.json",
            "3.json",
            "4.json.corrupt"
        ]
    );
    add_model(&mut store, 8);
}

#[test]
fn a_repeated_request_id_answers_the_first_id_also_after_a_restart() {
    let (dir, mut store) = Scratch::open("request-ids");
    assert_eq!(add(&mut store, "reach", 1.0, 7), Added::Stored(1));
    assert_eq!(add(&mut store, "reach", 9.0, 7), Added::Duplicate(1));
    assert_eq!(
        store.skills["reach"].demos[&1],
        demo(1.0),
        "the first demo stays"
    );
    assert_eq!(add(&mut store, "reach", 2.0, 0), Added::Stored(2));
    assert_eq!(
        add(&mut store, "reach", 2.0, 0),
        Added::Stored(3),
        "0 is no request id"
    );
    assert_eq!(add(&mut store, "reach", 4.0, 8), Added::Stored(4));
    assert_eq!(
        add(&mut store, "other", 1.0, 7),
        Added::Stored(1),
        "ids are per skill"
    );
    assert_eq!(
        names(&dir.demos()),
        [
            "1.json",
            "1.request",
            "2.json",
            "3.json",
            "4.json",
            "4.request"
        ]
    );
    drop(store);

    let mut store = open_clean(&dir);
    assert_eq!(add(&mut store, "reach", 9.0, 7), Added::Duplicate(1));
    assert_eq!(add(&mut store, "reach", 9.0, 8), Added::Duplicate(4));
    // A deleted demo's request is still answered: a retry does not bring it back.
    assert!(store.delete_demo("reach", 4, 1000).unwrap());
    assert_eq!(add(&mut store, "reach", 9.0, 8), Added::Duplicate(4));
    assert_eq!(add(&mut store, "reach", 5.0, 9), Added::Stored(5));
    drop(store);
    let (mut store, _) = open(&dir);
    assert_eq!(add(&mut store, "reach", 9.0, 8), Added::Duplicate(4));
    assert_eq!(add(&mut store, "reach", 9.0, 9), Added::Duplicate(5));
}

#[test]
fn only_the_newest_request_ids_are_remembered() {
    let mut requests = RecentRequests::default();
    let count = REMEMBERED_REQUESTS as u64 + 1;
    for id in 1..=count {
        requests.insert(1000 + id, id);
    }
    assert_eq!(requests.id_of(1001), None, "the oldest is forgotten");
    assert_eq!(requests.id_of(1002), Some(2));
    assert_eq!(requests.id_of(1000 + count), Some(count));
    assert_eq!(requests.id_by_request.len(), REMEMBERED_REQUESTS);
}

#[test]
fn loading_reports_what_it_found_and_did() {
    let (dir, mut store) = Scratch::open("anomalies");
    assert_eq!(add(&mut store, "reach", 1.0, 0), Added::Stored(1));
    assert_eq!(add(&mut store, "unchecked", 1.0, 0), Added::Stored(1));
    drop(store);
    // What crashes and bad disks leave behind.
    fs::write(dir.demos().join(".2.json.tmp"), b"{\"x\": [[1").unwrap();
    fs::write(dir.demos().join("2.request"), b"42\n").unwrap();
    fs::write(dir.demos().join("3.request"), b"forty-two").unwrap();
    fs::remove_file(dir.join("skills/unchecked/skill.json")).unwrap();

    let (mut store, anomalies) = open(&dir);
    let messages: Vec<String> = anomalies.iter().map(|a| a.to_string()).collect();
    assert_eq!(anomalies.len(), 4, "{messages:#?}");
    assert!(anomalies.contains(&Anomaly::PartialWrite(dir.demos().join(".2.json.tmp"))));
    assert!(anomalies.contains(&Anomaly::OrphanRequest {
        path: dir.demos().join("2.request"),
        request_id: 42,
        set_aside: dir.demos().join("2.request.orphan"),
    }));
    assert!(anomalies
        .iter()
        .any(|a| matches!(a, Anomaly::Corrupt { path, set_aside, .. }
        if *path == dir.demos().join("3.request") && *set_aside == dir.demos().join("3.request.corrupt"))));
    assert!(anomalies.contains(&Anomaly::Unchecked(
        dir.join("skills/unchecked/demos/1.json")
    )));
    // Each message says what was done.
    for (message, done) in messages.iter().zip(anomalies.iter().map(|a| match a {
        Anomaly::PartialWrite(_) => "removed".to_string(),
        Anomaly::Corrupt { set_aside, .. } | Anomaly::OrphanRequest { set_aside, .. } => {
            format!("renamed to {}", set_aside.display())
        }
        Anomaly::Unchecked(_) => "left in place".to_string(),
    })) {
        assert!(message.contains(&done), "{message:?} lacks {done:?}");
    }
    assert_eq!(
        names(&dir.demos()),
        ["1.json", "2.request.orphan", "3.request.corrupt"]
    );
    assert!(dir.join("skills/unchecked/demos/1.json").exists());
    // 2 and 3 stay taken, and request 42 was never stored.
    assert_eq!(add(&mut store, "reach", 4.0, 42), Added::Stored(4));
    drop(store);
    let (_store, anomalies) = open(&dir);
    assert_eq!(
        anomalies.len(),
        1,
        "only the unchecked demo is reported again"
    );
}

/// A tmpfs mounted on a directory for one test, unmounted when dropped.
struct Tmpfs {
    dir: PathBuf,
}

impl Tmpfs {
    /// `None` (after saying why) where this process may not mount.
    fn mount(dir: &Path, size: &str) -> Option<Tmpfs> {
        let size = format!("size={size}");
        let Err(reason) = mount(&["-t", "tmpfs", "-o", &size, "tmpfs"], dir) else {
            return Some(Tmpfs {
                dir: dir.to_path_buf(),
            });
        };
        // In CI the disk-fault tests must run: a runner that cannot mount fails them.
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "cannot mount a tmpfs here ({reason})"
        );
        println!("skipped: cannot mount a tmpfs here ({reason})");
        None
    }

    fn remount(&self, mode: &str) {
        let remount = format!("remount,{mode}");
        if let Err(reason) = mount(&["-o", &remount], &self.dir) {
            panic!("{remount}: {reason}");
        }
    }
}

/// Runs `mount ARGS DIR`; on failure, what it said.
fn mount(args: &[&str], dir: &Path) -> Result<(), String> {
    match Command::new("mount").args(args).arg(dir).output() {
        Ok(out) if out.status.success() => Ok(()),
        Ok(out) => Err(String::from_utf8_lossy(&out.stderr).trim().to_string()),
        Err(e) => Err(format!("mount: {e}")),
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.dir).status();
    }
}

/// The add failed because the disk refused it with `errno`, and says so.
fn assert_refused(err: &StoreError, errno: i32, says: &str) {
    assert!(err.is_unavailable(), "{err:?}");
    let (StoreError::Io { source, .. } | StoreError::Rename { source, .. }) = err else {
        unreachable!("unavailable errors carry the OS error")
    };
    assert_eq!(source.raw_os_error(), Some(errno), "{err}");
    assert!(err.to_string().contains(says), "{err}");
}

/// A disk-fault test's start: the skills on a tmpfs of their own, the lock file on the
/// roomy disk, and a store holding demo 1 of "reach". Tests bind the fields in this order,
/// so that a failing one drops the store, then unmounts, then removes the directory and lets
/// the next test run.
struct SmallDisk {
    scratch: Scratch,
    dir: PathBuf,
    skills: PathBuf,
    disk: Tmpfs,
    /// Where the demos of "reach" are stored.
    demos: PathBuf,
    store: Store,
}

impl SmallDisk {
    /// `None` (the test's directory removed) where this process may not mount.
    fn mount(test: &str, size: &str) -> Option<SmallDisk> {
        let scratch = Scratch::new(test);
        let dir = scratch.dir.clone();
        let skills = dir.join("skills");
        fs::create_dir_all(&skills).unwrap();
        let disk = Tmpfs::mount(&skills, size)?;
        let demos = skills.join("reach/demos");
        let (mut store, _) = open(&dir);
        assert_eq!(add(&mut store, "reach", 1.0, 1), Added::Stored(1));
        Some(SmallDisk {
            scratch,
            dir,
            skills,
            disk,
            demos,
            store,
        })
    }
}

#[test]
fn a_full_disk_fails_the_add_cleanly_and_the_store_keeps_serving() {
    let Some(SmallDisk {
        scratch: _scratch,
        dir,
        skills,
        disk,
        demos,
        mut store,
    }) = SmallDisk::mount("full-disk", "256k")
    else {
        return;
    };

    let filler_path = skills.join("filler");
    let mut filler = File::create(&filler_path).unwrap();
    let page = vec![0u8; 4096];
    let full = loop {
        if let Err(e) = filler.write_all(&page) {
            break e;
        }
    };
    assert_eq!(full.raw_os_error(), Some(libc::ENOSPC), "{full}");

    // Full: the request id cannot be written.
    let err = store.add_demo("reach", &meta(), demo(2.0), 2).unwrap_err();
    println!("full disk: {err}");
    assert_refused(&err, libc::ENOSPC, "No space left on device");
    assert!(err.to_string().contains(".2.request.tmp"), "{err}");
    assert_eq!(names(&demos), ["1.json", "1.request"]);

    // One page free: the request id fits, the demo does not, and the request id goes.
    let len = filler.metadata().unwrap().len();
    filler.set_len(len.div_ceil(4096) * 4096 - 4096).unwrap();
    let err = store.add_demo("reach", &meta(), demo(2.0), 2).unwrap_err();
    println!("one page free: {err}");
    assert_refused(&err, libc::ENOSPC, "No space left on device");
    assert!(err.to_string().contains(".2.json.tmp"), "{err}");
    assert_eq!(names(&demos), ["1.json", "1.request"]);

    // A new skill cannot even get its skill.json, and is not made up in memory.
    let err = store.add_demo("other", &meta(), demo(1.0), 0).unwrap_err();
    println!("new skill on a full disk: {err}");
    assert_refused(&err, libc::ENOSPC, "the disk is full");
    assert!(!store.skills.contains_key("other"));

    // Nothing changed in memory; the earlier demo is served.
    let reach = &store.skills["reach"];
    assert_eq!(reach.last_id, 1);
    assert_eq!(reach.demos.len(), 1);
    assert_eq!(reach.demos[&1], demo(1.0));
    assert_eq!(reach.requests.id_of(2), None);

    // Space again: the retry gets the next id, not a gap and not a duplicate.
    drop(filler);
    fs::remove_file(&filler_path).unwrap();
    assert_eq!(add(&mut store, "reach", 2.0, 2), Added::Stored(2));
    drop(store);
    let mut store = open_clean(&dir);
    assert_eq!(store.skills["reach"].demos.len(), 2);
    assert_eq!(add(&mut store, "reach", 2.0, 2), Added::Duplicate(2));
    drop(store);
    drop(disk);
}

#[test]
fn a_read_only_disk_fails_the_add_cleanly() {
    let Some(SmallDisk {
        scratch: _scratch,
        disk,
        demos,
        mut store,
        ..
    }) = SmallDisk::mount("read-only", "1m")
    else {
        return;
    };
    add_model(&mut store, 1);

    disk.remount("ro");
    let err = store.add_demo("reach", &meta(), demo(2.0), 2).unwrap_err();
    println!("read-only disk: {err}");
    assert_refused(&err, libc::EROFS, "Read-only file system");
    let err = store.add_model("reach", model(-2.0)).unwrap_err();
    println!("read-only disk, model: {err}");
    assert_refused(&err, libc::EROFS, "remount it read-write");
    let err = store.add_demo("other", &meta(), demo(1.0), 0).unwrap_err();
    assert_refused(&err, libc::EROFS, "Read-only file system");
    assert!(!store.skills.contains_key("other"));
    let reach = &store.skills["reach"];
    assert_eq!((reach.last_id, reach.last_version), (1, 1));
    assert_eq!(reach.demos[&1], demo(1.0));

    disk.remount("rw");
    assert_eq!(names(&demos), ["1.json", "1.request"]);
    assert_eq!(add(&mut store, "reach", 2.0, 2), Added::Stored(2));
    add_model(&mut store, 2);
    drop(store);
    drop(disk);
}

// Orientation (issue 26) and data directories: the store keeps demos and models as the files'
// JSON (`Demo`, `ModelFile`), not as wire messages, so the wire's new versions leave its form
// as it was; the orientation keys (`q`, `mu_q`) are optional in it.

/// `skill.json` and a demo as a trainer before orientation wrote them: no `q`.
const OLD_META: &str = r#"{"dt":0.01,"frame_names":["start"],"dim":2,"input_dim":1}"#;
const OLD_DEMO: &str =
    r#"{"x":[[0.5,0.0],[0.5,1.0]],"frames":[{"A":[[1.0,0.0],[0.0,1.0]],"b":[0.0,0.0]}]}"#;

#[test]
fn a_data_directory_from_before_orientation_loads_without_it() {
    let dir = Scratch::new("before-orientation");
    let skill = dir.join("skills/reach");
    fs::create_dir_all(skill.join("demos")).unwrap();
    fs::write(skill.join("skill.json"), OLD_META).unwrap();
    fs::write(skill.join("demos/1.json"), OLD_DEMO).unwrap();
    let model_path = skill.join("models/1.json");
    write_model(&model_path, &model(-1.0)).unwrap();
    // The model file as before: a model without orientation is written with no `mu_q` key.
    let json: serde_json::Value = serde_json::from_slice(&fs::read(&model_path).unwrap()).unwrap();
    assert!(json.get("mu_q").is_none(), "{json}");
    assert!(json.get("priors").is_some(), "{json}");

    let store = open_clean(&dir);
    let reach = &store.skills["reach"];
    assert_eq!(reach.meta.as_ref(), Some(&meta()));
    assert_eq!(reach.demos[&1], demo(0.5));
    assert_eq!(reach.demos[&1].q, None);
    let (version, loaded) = reach.latest_model.as_ref().unwrap();
    assert_eq!((*version, loaded), (1, &model(-1.0)));
    assert_eq!(loaded.mu_q, None);
}

#[test]
fn a_demo_and_a_model_with_orientation_come_back_with_it_after_a_restart() {
    let (dir, mut store) = Scratch::open("with-orientation");
    let turn = Demo {
        q: Some(vec![vec![0.0, 0.0, 0.0, 1.0], vec![0.0, 0.0, 0.6, 0.8]]),
        ..demo(0.5)
    };
    let id = store
        .add_demo("reach", &meta(), turn.clone(), 0)
        .unwrap()
        .id();
    // V = 3 (t, x, y), and 3 tangent coordinates of the orientation.
    let identity6: Vec<Vec<f64>> = (0..6)
        .map(|r| (0..6).map(|c| f64::from(u8::from(r == c))).collect())
        .collect();
    let with_q = ModelFile {
        mu_q: Some(vec![vec![[0.0, 0.6, 0.0, 0.8]]]),
        sigma: vec![vec![identity6]],
        ..model(-1.0)
    };
    assert_eq!(store.add_model("reach", with_q.clone()).unwrap(), 1);
    drop(store);

    let store = open_clean(&dir);
    let reach = &store.skills["reach"];
    assert_eq!(reach.demos[&id], turn);
    assert_eq!(reach.latest_model.as_ref(), Some(&(1, with_q)));
}
