//! Golden byte files of every message (`proto/golden/*.bin`): the wire format may not change by
//! accident, and the Python client is tested against the same files. A missing or different
//! file fails; `SKILLSPRING_UPDATE_GOLDEN=1 cargo test -p skillspring-proto` rewrites them (do
//! that only with a schema version bump). A second test decodes some of them by hand, byte by
//! byte as WIRE.md describes, without the codec.

use std::path::PathBuf;

use skillspring_proto::wire::*;
use skillspring_proto::{
    Demo, FrameMatrix, FrameOffset, FrameSpec, InputKind, KpRange, ReproFile, TrainingSettings,
};
use skillspring_test_support::golden_dir;
use skillspring_test_support::messages::{fixed_frame_2d, moving_frame};

fn demo_upload() -> DemoUpload {
    let demo = Demo {
        q: Some(vec![vec![0.0, 0.0, 0.0, 1.0], vec![0.0, 0.0, -0.6, -0.8]]),
        t: Some(vec![0.5, 1.0]),
        x: vec![vec![1.0, 2.0], vec![3.0, 4.0]],
        dx: None,
        ddx: None,
        input: None,
        frames: vec![
            FrameSpec {
                a: FrameMatrix::Constant(vec![vec![1.0, 0.0], vec![0.0, 1.0]]),
                b: FrameOffset::Constant(vec![0.0, 0.0]),
            },
            FrameSpec {
                a: FrameMatrix::Constant(vec![vec![0.0, -1.0], vec![1.0, 0.0]]),
                b: FrameOffset::Moving(vec![vec![1.0, 1.0], vec![2.0, 2.0]]),
            },
        ],
    };
    DemoUpload {
        dt: 0.5,
        frame_names: vec!["start".into(), "goal".into()],
        demo: WireDemo::from_demo(&demo).unwrap(),
        request_id: 0x0102_0304_0506_0708,
    }
}

fn settings() -> TrainingSettings {
    TrainingSettings {
        kv: Some(14.0),
        smooth: Some(0.125),
        variable_stiffness: Some(KpRange {
            kp_min: 50.0,
            kp_max: 200.0,
        }),
        ..TrainingSettings::with_components(3)
    }
}

fn model_message() -> ModelMessage {
    ModelMessage {
        skill: "reach".into(),
        version: 2,
        model: WireModel {
            components: 1,
            frames: 1,
            dim: 2,
            priors: vec![1.0],
            mu: vec![0.5, 1.5],
            sigma: vec![1.0, 0.25, 0.25, 2.0],
            frame_names: vec!["goal".into()],
            kp: 100.0,
            kv: 200f64.sqrt(),
            input_kind: InputKind::Time,
            input_dim: 1,
            phase_alpha: 100f64.ln(),
            phase_tau: 2.0,
            input_min: vec![0.01],
            input_max: vec![2.0],
            dt: 0.01,
            steps: 200,
            log_likelihood: -1.25,
            iterations: 7,
            log_likelihood_history: vec![-3.0, -1.25],
            settings: TrainingSettings::with_components(1),
            mu_q: vec![],
        },
    }
}

/// `model_message()` with orientation: one quaternion, sigma over V + 3 = 5 coordinates.
fn model_message_q() -> ModelMessage {
    let mut m = model_message();
    m.model.mu_q = vec![0.0, 0.6, 0.0, 0.8];
    m.model.sigma = (0..25)
        .map(|k| {
            if k % 6 == 0 {
                1.0 + k as f64 / 8.0
            } else {
                0.0
            }
        })
        .collect();
    m
}

fn job_status() -> JobStatus {
    JobStatus {
        skill: "reach".into(),
        job: 4,
        state: JobState::Running,
        iteration: 3,
        max_iter: 100,
        log_likelihood: -2.5,
        elapsed_s: 0.125,
        model_version: 0,
        message: String::new(),
        converged: false,
        warnings: vec!["w".into()],
    }
}

/// The golden file `name` and its bytes: first rewritten to `current` with
/// SKILLSPRING_UPDATE_GOLDEN=1, else only read.
fn golden_file(name: &str, current: &[u8]) -> (PathBuf, Vec<u8>) {
    let path = golden_dir().join(name);
    if std::env::var_os("SKILLSPRING_UPDATE_GOLDEN").is_some() {
        std::fs::write(&path, current).unwrap();
    }
    let golden = std::fs::read(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (create it with SKILLSPRING_UPDATE_GOLDEN=1)",
            path.display()
        )
    });
    (path, golden)
}

fn check<M: Message + PartialEq + std::fmt::Debug>(name: &str, message: &M) {
    let bytes = encode(message);
    let (path, golden) = golden_file(&format!("{name}.bin"), &bytes);
    assert_eq!(
        bytes,
        golden,
        "{name}: the encoding differs from {}",
        path.display()
    );
    let back: M = decode(&encoding_of::<M>(), &golden).unwrap();
    assert_eq!(&back, message, "{name}: decoding the golden bytes");
}

#[test]
fn every_message_matches_its_golden_bytes() {
    check("DemoUpload", &demo_upload());
    check(
        "DemoAdded",
        &DemoAdded {
            id: 7,
            samples: 200,
        },
    );
    check(
        "DemoList",
        &DemoList {
            skill: "reach".into(),
            dt: 0.01,
            frame_names: vec!["start".into(), "goal".into()],
            demos: vec![
                DemoInfo {
                    id: 1,
                    samples: 200,
                    dim: 2,
                },
                DemoInfo {
                    id: 2,
                    samples: 180,
                    dim: 2,
                },
            ],
        },
    );
    check("DemoDeleted", &DemoDeleted { id: 3 });
    check(
        "TrainRequest",
        &TrainRequest {
            settings: settings(),
        },
    );
    check("TrainAccepted", &TrainAccepted { job: 4 });
    check("CancelRequest", &CancelRequest { job: 4 });
    check("JobStatus", &job_status());
    check(
        "JobList",
        &JobList {
            jobs: vec![job_status()],
        },
    );
    check("ModelMessage", &model_message_q());
    check(
        "FramePose",
        &FramePose {
            a: vec![0.0, -1.0, 1.0, 0.0],
            b: vec![0.5, 0.25],
            captured_ns: 1_796_000_000_123_456_789,
        },
    );
    check(
        "ReproducerControl",
        &ReproducerControl {
            command: ControlCommand::SetTimeScale,
            time_scale: 0.5,
            skill: String::new(),
            effector: Some(1),
            requester: "a1b2c3d4e5f60718".into(),
        },
    );
    check(
        "ReproducerStatus",
        &ReproducerStatus {
            robot: "arm".into(),
            skill: "reach".into(),
            state: ReproducerState::HoldingStale,
            model_version: 2,
            running: true,
            t: 0.75,
            time_scale: 1.0,
            ticks: 750,
            stale_frames: 2,
            stale: vec![StaleFrame {
                name: "goal".into(),
                age_s: Some(0.25),
            }],
            effector: 1,
            refused_models: 1,
            refused_poses: 3,
            tick_errors: 0,
        },
    );
    check(
        "ReproducerTelemetry",
        &ReproducerTelemetry {
            robot: "arm".into(),
            skill: "reach".into(),
            effector: 1,
            state: ReproducerState::Running,
            model_version: 2,
            state_seq: 9,
            t: 0.01,
            input: vec![0.01],
            attractor: vec![1.0, 2.0],
            attractor_cov: vec![1.0, 0.0, 0.0, 1.0],
            stiffness: vec![100.0, 0.0, 0.0, 100.0],
            x: vec![0.5, 0.5],
            relevance: vec![0.25, 0.75],
            relevance_axes: vec![0.125, 0.5, 0.875, 0.5],
            stale_frames: 0,
            q: vec![0.0, 0.0, 0.0, 1.0],
            q_attractor: vec![0.0, 0.6, 0.0, 0.8],
            orientation_residual: vec![0.5, 0.25],
        },
    );
    check(
        "LoopStats",
        &LoopStats {
            ticks: 1000,
            late_ticks: 1,
            latency_p50_us: 40.0,
            latency_p99_us: 80.0,
            latency_p999_us: 120.0,
            latency_max_us: 300.0,
            tick_p50_us: 4.0,
            tick_p99_us: 6.0,
            tick_max_us: 20.0,
            effector: 1,
        },
    );
    check(
        "ReproduceRequest",
        &ReproduceRequest {
            version: 0,
            frames: vec![
                fixed_frame_2d([0.0, 0.0]),
                moving_frame(
                    vec![1.0, 0.0, 0.0, 1.0, 0.0, -1.0, 1.0, 0.0],
                    vec![1.0, 1.0, 2.0, 2.0],
                ),
            ],
            input_dim: 0,
            input: vec![],
            x0: vec![0.5, -0.5],
            dt: None,
            steps: Some(2),
            stiffness: StiffnessKind::Variable,
            kp_min: Some(50.0),
            kp_max: None,
            covariance: CovarianceKind::Paper,
            samples: 1,
            seed: 3,
            noise_correlation: Some(0.25),
            q0: vec![0.0, 0.0, 0.6, 0.8],
        },
    );
    check("Reproduction", &reproduction());
    check(
        "ErrorReply",
        &ErrorReply {
            code: ErrorCode::TooLarge,
            message: "demo of 104857600 bytes exceeds the limit".into(),
        },
    );
}

fn reproduction() -> Reproduction {
    Reproduction {
        skill: "reach".into(),
        model_version: 2,
        steps: 2,
        dim: 1,
        input_dim: 1,
        frames: 2,
        components: 1,
        sample_count: 1,
        t: vec![0.01, 0.02],
        input: vec![0.01, 0.02],
        attractor: vec![1.0, 1.5],
        attractor_cov: vec![0.25, 0.5],
        x: vec![0.0, 0.125],
        dx: vec![0.5, 1.0],
        ddx: vec![50.0, 25.0],
        relevance: vec![0.75, 0.25, 0.5, 0.5],
        relevance_axes: vec![0.625, 0.375, 0.5, 0.5],
        activations: vec![1.0, 1.0],
        stiffness_mode: StiffnessKind::Constant,
        stiffness: vec![],
        sample_attractor: vec![1.25, 1.75],
        sample_x: vec![0.0, 0.25],
        world_mu: vec![0.5, 1.0],
        world_sigma: vec![1.0, 0.5, 0.5, 2.0],
        q_attractor: vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.6, 0.8],
        q_cov: vec![
            0.5, 0.0, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0, 0.125, //
            0.25, 0.0, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0, 0.25,
        ],
        q: vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.28, 0.96],
        omega: vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.5],
        q_relevance: vec![0.5, 0.5, 0.875, 0.125],
    }
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().unwrap())
}
fn f64_at(b: &[u8], at: usize) -> f64 {
    f64::from_le_bytes(b[at..at + 8].try_into().unwrap())
}

#[test]
fn golden_bytes_read_by_hand_as_wire_md_says() {
    // DemoAdded: id u64, samples u64.
    let b = encode(&DemoAdded {
        id: 7,
        samples: 200,
    });
    assert_eq!(b.len(), 16);
    assert_eq!((u64_at(&b, 0), u64_at(&b, 8)), (7, 200));

    // ErrorReply: code u32 (variant index), message: u64 length + UTF-8.
    let b = encode(&ErrorReply {
        code: ErrorCode::Conflict,
        message: "busy".into(),
    });
    assert_eq!(u32::from_le_bytes(b[0..4].try_into().unwrap()), 2);
    assert_eq!(u64_at(&b, 4), 4);
    assert_eq!(&b[12..], b"busy");

    // DemoUpload: dt f64, frame_names (u64 count, then u64 length + bytes each), then the demo:
    // samples u64, dim u64, t (u64 length + f64s), x (u64 length + f64s), ...
    let b = encode(&demo_upload());
    assert_eq!(f64_at(&b, 0), 0.5);
    assert_eq!(u64_at(&b, 8), 2);
    assert_eq!(u64_at(&b, 16), 5);
    assert_eq!(&b[24..29], b"start");
    assert_eq!(u64_at(&b, 29), 4);
    assert_eq!(&b[37..41], b"goal");
    let mut at = 41;
    assert_eq!((u64_at(&b, at), u64_at(&b, at + 8)), (2, 2)); // samples, dim
    at += 16;
    assert_eq!(u64_at(&b, at), 2); // t
    assert_eq!((f64_at(&b, at + 8), f64_at(&b, at + 16)), (0.5, 1.0));
    at += 24;
    assert_eq!(u64_at(&b, at), 4); // x, row-major
    let x: Vec<f64> = (0..4).map(|k| f64_at(&b, at + 8 + 8 * k)).collect();
    assert_eq!(x, [1.0, 2.0, 3.0, 4.0]);
    at += 40;
    assert_eq!((u64_at(&b, at), u64_at(&b, at + 8)), (0, 0)); // dx, ddx absent
    at += 16;
    assert_eq!((u64_at(&b, at), u64_at(&b, at + 8)), (0, 0)); // input_dim, input
    at += 16;
    assert_eq!(u64_at(&b, at), 2); // two frames
    at += 8;
    assert_eq!(b[at], 0); // frame 0 constant
    assert_eq!(u64_at(&b, at + 1), 4);
    at += 1 + 8 + 32;
    assert_eq!(u64_at(&b, at), 2);
    at += 8 + 16;
    assert_eq!(b[at], 1); // frame 1 moves (its b does): A repeated per sample
    assert_eq!(u64_at(&b, at + 1), 8);
    at += 1 + 8 + 64;
    assert_eq!(u64_at(&b, at), 4);
    at += 8 + 32;
    assert_eq!(u64_at(&b, at), 8); // q, N*4, x y z w per sample
    let q: Vec<f64> = (0..8).map(|k| f64_at(&b, at + 8 + 8 * k)).collect();
    assert_eq!(q, [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -0.6, -0.8]);
    at += 8 + 64;
    assert_eq!(u64_at(&b, at), 0x0102_0304_0506_0708); // request_id
    at += 8;
    assert_eq!(at, b.len());

    // ReproducerTelemetry/5 ends with relevance (P = 2), relevance_axes (P*D = 4, [j][d]),
    // stale_frames, then q and q_attractor (4 each) and orientation_residual (2).
    let b = std::fs::read(golden_dir().join("ReproducerTelemetry.bin")).unwrap();
    assert_eq!(f64_at(&b, b.len() - 8), 0.25);
    let end = b.len() - 2 * (8 + 32) - (8 + 16);
    let at = end - 8 - (8 + 32) - (8 + 16);
    assert_eq!(u64_at(&b, at), 2);
    assert_eq!(u64_at(&b, at + 24), 4);
    let axes: Vec<f64> = (0..4).map(|k| f64_at(&b, at + 32 + 8 * k)).collect();
    assert_eq!(axes, [0.125, 0.5, 0.875, 0.5]);
    assert_eq!(u64_at(&b, end - 8), 0);
    assert_eq!((u64_at(&b, end), u64_at(&b, end + 40)), (4, 4));
    let q_hat: Vec<f64> = (0..4).map(|k| f64_at(&b, end + 48 + 8 * k)).collect();
    assert_eq!(q_hat, [0.0, 0.6, 0.0, 0.8]);

    // ModelMessage/4 ends with the model's settings, then mu_q (K*P*4).
    let b = std::fs::read(golden_dir().join("ModelMessage.bin")).unwrap();
    let at = b.len() - (8 + 32);
    assert_eq!(u64_at(&b, at), 4);
    let mu_q: Vec<f64> = (0..4).map(|k| f64_at(&b, at + 8 + 8 * k)).collect();
    assert_eq!(mu_q, [0.0, 0.6, 0.0, 0.8]);
}

#[test]
fn wrong_schema_truncation_and_trailing_bytes_are_refused() {
    let bytes = encode(&DemoAdded { id: 1, samples: 2 });
    let wrong = decode::<DemoAdded>(&encoding_of::<DemoDeleted>(), &bytes).unwrap_err();
    assert!(matches!(wrong, DecodeError::WrongSchema { .. }), "{wrong}");
    assert!(decode::<DemoAdded>("application/json", &bytes).is_err());
    let short = decode::<DemoAdded>(&encoding_of::<DemoAdded>(), &bytes[..9]).unwrap_err();
    assert!(matches!(short, DecodeError::Malformed { .. }), "{short}");
    let mut long = bytes.clone();
    long.push(0);
    assert!(matches!(
        decode::<DemoAdded>(&encoding_of::<DemoAdded>(), &long),
        Err(DecodeError::TrailingBytes { extra: 1, .. })
    ));
    // A length prefix far beyond the payload must not allocate or panic.
    let mut huge = encode(&DemoDeleted { id: 0 });
    huge.clear();
    huge.extend_from_slice(&u64::MAX.to_le_bytes());
    assert!(decode_bytes::<JobList>(&huge).is_err());
}

#[test]
fn a_claimed_string_length_beyond_the_payload_is_refused_naming_the_field() {
    // The 24-byte query that aborted the trainer: dt, one frame name, a name of 2^44 bytes.
    let mut bytes = 1.0f64.to_le_bytes().to_vec();
    bytes.extend(1u64.to_le_bytes());
    bytes.extend((1u64 << 44).to_le_bytes());
    let e = decode::<DemoUpload>(&encoding_of::<DemoUpload>(), &bytes).unwrap_err();
    assert_eq!(
        e.to_string(),
        "malformed skillspring/DemoUpload/3 payload: at frame_names[0]: claims a length of 17592186044416 but only 0 bytes remain"
    );
    // The same inside a nested struct: the path goes down to it.
    let mut model = encode(&ReproducerControl {
        skill: "reach".into(),
        time_scale: 1.0,
        ..ReproducerControl::new(ControlCommand::SelectSkill)
    });
    model.truncate(12);
    model.extend(u64::MAX.to_le_bytes());
    let e = decode_bytes::<ReproducerControl>(&model).unwrap_err();
    assert!(
        e.to_string()
            .ends_with("at skill: claims a length of 18446744073709551615 but only 0 bytes remain"),
        "{e}"
    );
}

#[test]
fn flat_forms_round_trip_and_check_their_lengths() {
    let up = demo_upload();
    let demo = up.demo.to_demo().unwrap();
    assert_eq!(WireDemo::from_demo(&demo).unwrap(), up.demo);
    let mut bad = up.demo.clone();
    bad.x.pop();
    assert!(bad
        .to_demo()
        .unwrap_err()
        .to_string()
        .contains("x has 3 numbers but 4 were expected"));
    let mut bad = up.demo.clone();
    bad.samples = u64::MAX;
    assert!(bad.to_demo().is_err());
    let m = model_message().model;
    let file = m.to_model_file().unwrap();
    assert_eq!(WireModel::from_model_file(&file).unwrap(), m);
    let mut bad = m.clone();
    bad.sigma.push(0.0);
    assert!(bad.to_model_file().is_err());

    // A reproduction and its relevance per axis (N x P x D) come back as they went.
    let r = reproduction();
    let (file, axes) = (
        r.to_repro_file().unwrap(),
        r.relevance_axes_steps().unwrap(),
    );
    assert_eq!(
        axes,
        [vec![vec![0.625], vec![0.375]], vec![vec![0.5], vec![0.5]]]
    );
    assert_eq!(
        Reproduction {
            world_mu: r.world_mu.clone(),
            world_sigma: r.world_sigma.clone(),
            ..Reproduction::from_repro_file("reach", 2, &file, &axes).unwrap()
        },
        r
    );
    assert!(Reproduction::from_repro_file("reach", 2, &file, &axes[..1])
        .unwrap_err()
        .to_string()
        .contains("relevance_axes has 2 numbers but 4 were expected"));
    let mut bad = r.clone();
    bad.relevance_axes.pop();
    for e in [
        bad.to_repro_file().unwrap_err(),
        bad.relevance_axes_steps().unwrap_err(),
    ] {
        assert!(
            e.to_string()
                .contains("relevance_axes has 3 numbers but 4 were expected"),
            "{e}"
        );
    }
    // Sizes that multiply past the payload are refused before anything is allocated.
    let mut bad = r.clone();
    bad.frames = u64::from(u32::MAX);
    bad.dim = u64::from(u32::MAX);
    assert!(bad.relevance_axes_steps().is_err());
}

#[test]
fn the_orientation_survives_the_flat_forms_and_misfits_are_refused() {
    let up = demo_upload();
    let demo = up.demo.to_demo().unwrap();
    assert_eq!(demo.q.as_ref().map(|q| q[1][3]), Some(-0.8));
    let mut bad = up.demo.clone();
    bad.q.pop();
    let e = bad.to_demo().unwrap_err().to_string();
    assert!(e.contains("q has 7 numbers but 8 were expected"), "{e}");

    let m = model_message_q().model;
    let file = m.to_model_file().unwrap();
    assert_eq!(file.mu_q, Some(vec![vec![[0.0, 0.6, 0.0, 0.8]]]));
    assert_eq!((file.sigma[0][0].len(), file.sigma[0][0][4][4]), (5, 4.0));
    assert_eq!(WireModel::from_model_file(&file).unwrap(), m);
    // sigma over V only beside mu_q, mu_q of another count: refused both ways.
    let mut bad = m.clone();
    bad.sigma.truncate(4);
    let e = bad.to_model_file().unwrap_err().to_string();
    assert!(
        e.contains("sigma has 4 numbers but 25 were expected"),
        "{e}"
    );
    let mut bad = m.clone();
    bad.mu_q.extend([0.0, 0.0, 0.0, 1.0]);
    let e = bad.to_model_file().unwrap_err().to_string();
    assert!(e.contains("mu_q has 8 numbers but 4 were expected"), "{e}");
    let mut bad = file.clone();
    bad.sigma = model_message().model.to_model_file().unwrap().sigma;
    let e = WireModel::from_model_file(&bad).unwrap_err().to_string();
    assert!(e.contains("sigma[0][0]"), "{e}");
    let mut bad = file.clone();
    bad.mu_q = Some(vec![vec![]]);
    let e = WireModel::from_model_file(&bad).unwrap_err().to_string();
    assert!(
        e.contains("mu_q[0] has 0 numbers but 1 were expected"),
        "{e}"
    );
    // Sizes from the wire that overflow are refused before allocating.
    let mut bad = m.clone();
    bad.dim = u64::from(u32::MAX);
    bad.components = u64::from(u32::MAX);
    assert!(bad.to_model_file().is_err());

    let r = reproduction();
    let file = r.to_repro_file().unwrap();
    assert_eq!(file.q.as_ref().map(|q| q[1][2]), Some(0.28));
    assert_eq!(file.q_cov.as_ref().map(|c| c[0][2][2]), Some(0.125));
    assert_eq!(file.omega.as_ref().map(|w| w[1][2]), Some(0.5));
    assert_eq!(file.q_attractor.as_ref().map(|q| q[1][3]), Some(0.8));
    assert_eq!(file.q_relevance.as_ref().map(|r| r[1][0]), Some(0.875));
    for field in ["q_attractor", "q_cov", "q", "omega", "q_relevance"] {
        let mut bad = r.clone();
        match field {
            "q_attractor" => bad.q_attractor.pop(),
            "q_cov" => bad.q_cov.pop(),
            "q" => bad.q.pop(),
            "omega" => bad.omega.pop(),
            _ => bad.q_relevance.pop(),
        };
        let e = bad.to_repro_file().unwrap_err().to_string();
        assert!(e.starts_with(&format!("{field} has")), "{field}: {e}");
    }
    let mut short = file.clone();
    short.q.as_mut().unwrap().pop();
    let axes = r.relevance_axes_steps().unwrap();
    let e = Reproduction::from_repro_file("reach", 2, &short, &axes).unwrap_err();
    assert!(e.to_string().contains("q (steps) has 1"), "{e}");
    // Without orientation every field is empty and comes back as None.
    let none = ReproFile {
        q_attractor: None,
        q_cov: None,
        q: None,
        omega: None,
        q_relevance: None,
        ..file
    };
    let flat = Reproduction::from_repro_file("reach", 2, &none, &axes).unwrap();
    assert!(flat.q.is_empty() && flat.q_cov.is_empty() && flat.omega.is_empty());
    assert!(flat.q_relevance.is_empty());
    assert_eq!(flat.to_repro_file().unwrap(), none);
}

/// A JSON golden file: written with SKILLSPRING_UPDATE_GOLDEN=1, else compared.
fn check_json(name: &str, value: &serde_json::Value) {
    let text = serde_json::to_string_pretty(value).unwrap() + "\n";
    let (path, golden) = golden_file(name, text.as_bytes());
    let golden = String::from_utf8(golden).expect("a UTF-8 golden file");
    assert_eq!(
        golden,
        text,
        "{} differs from what the code gives (rewrite it with SKILLSPRING_UPDATE_GOLDEN=1 if the change is meant, then update the Python client)",
        path.display()
    );
}

#[test]
fn every_key_and_the_name_rule_match_their_golden_file() {
    use skillspring_proto::keys::{check_name, Keys, DEFAULT_PREFIX};
    // Sample arguments, under a prefix of two chunks.
    let k = Keys::new("lab/site1").unwrap();
    let (skill, frame, robot, id, service, instance) = ("reach", "goal", "arm", 7, "trainer", "t1");
    let (name, effector) = ("box", 1);
    let keys = serde_json::json!({
        "demo_add": k.demo_add(skill),
        "demo_list": k.demo_list(skill),
        "demo_get": k.demo_get(skill, id),
        "demo_delete": k.demo_delete(skill, id),
        "demo_restore": k.demo_restore(skill, id),
        "demos_all": k.demos_all(),
        "train": k.train(skill),
        "train_cancel": k.train_cancel(skill),
        "train_jobs": k.train_jobs(skill),
        "train_all": k.train_all(),
        "progress": k.progress(skill),
        "model": k.model(skill),
        "models_all": k.models_all(),
        "reproduce": k.reproduce(skill),
        "reproduce_all": k.reproduce_all(),
        "frame": k.frame(skill, frame),
        "frames_all": k.frames_all(),
        "pose": k.pose(name),
        "poses_all": k.poses_all(),
        "effector_pose": k.effector_pose(robot, effector),
        "reproducer_control": k.reproducer_control(robot),
        "telemetry": k.telemetry(robot),
        "loop_stats": k.loop_stats(robot),
        "joint_push": k.joint_push(robot),
        "alive": k.alive(service, instance),
        "alive_all": k.alive_all(service),
        "alive_reproducer": k.alive_reproducer(robot, effector as u64),
        "alive_reproducers": k.alive_reproducers(robot),
        "alive_reproducers_all": k.alive_reproducers_all(),
    });
    let candidates = [
        "reach",
        "a",
        "A-Z_0.9",
        ".",
        "..",
        "",
        "has space",
        "slash/ed",
        "star*",
        "ü",
        &"x".repeat(64),
        &"x".repeat(65),
    ];
    let names: serde_json::Map<String, serde_json::Value> = candidates
        .iter()
        .map(|n| (n.to_string(), check_name("skill", n).is_ok().into()))
        .collect();
    check_json(
        "keys.json",
        &serde_json::json!({
            "default_prefix": DEFAULT_PREFIX,
            "prefix": k.prefix(),
            "args": {"skill": skill, "frame": frame, "robot": robot, "id": id,
                     "service": service, "instance": instance,
                     "name": name, "effector": effector},
            "keys": keys,
            "name_is_valid": names,
        }),
    );
}

#[test]
fn the_defaults_match_their_golden_file() {
    use skillspring_proto::keys::{DEFAULT_ENDPOINT, DEFAULT_LISTEN_EPHEMERAL};
    let mut training = serde_json::to_value(TrainingSettings::with_components(1)).unwrap();
    training.as_object_mut().unwrap().remove("components");
    check_json(
        "defaults.json",
        &serde_json::json!({
            "endpoint": DEFAULT_ENDPOINT,
            "listen_ephemeral": DEFAULT_LISTEN_EPHEMERAL,
            "far_start_share": skillspring_proto::FAR_START_SHARE,
            "training": training,
        }),
    );
}
