//! `skill synth --orientation`: the demos gain `q` (one unit quaternion per sample), the
//! bimanual tasks' other-hand frame turns with that hand's q, and nothing else changes; without the flag there is none; a 2-D reach cannot carry one and is refused.

mod common;

use std::path::Path;

use skillspring_proto::DemosFile;

use common::{ok, one_line_error, s, scratch, skill};

fn read(path: &Path) -> DemosFile {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn synth_orientation_adds_q_only() {
    let dir = scratch("synth-orientation");
    for task in ["reach", "clap", "track", "sweep"] {
        let (plain, with) = (
            dir.join(format!("{task}.json")),
            dir.join(format!("{task}-q.json")),
        );
        let args = |out: &Path| {
            vec!["synth", "--task", task, "--seed", "4", "-o", s(out)]
                .into_iter()
                .map(String::from)
                .collect::<Vec<_>>()
        };
        let run = |a: Vec<String>| skill(&a.iter().map(String::as_str).collect::<Vec<_>>());
        ok(&run(args(&plain)));
        let mut oriented = args(&with);
        oriented.push("--orientation".into());
        ok(&run(oriented));
        let (plain, mut with) = (read(&plain), read(&with));
        assert!(
            plain.demos.iter().all(|d| d.q.is_none()),
            "{task}: no q without the flag"
        );
        for d in &mut with.demos {
            let q =
                d.q.take()
                    .unwrap_or_else(|| panic!("{task}: q with --orientation"));
            assert_eq!(q.len(), d.x.len(), "{task}");
            for row in &q {
                let size = row.iter().map(|v| v * v).sum::<f64>().sqrt();
                assert!(
                    row.len() == 4 && (size - 1.0).abs() < 1e-9,
                    "{task}: {row:?}"
                );
            }
        }
        // Bimanual: the other hand's frame turns with that hand's q (its position stays).
        if let Some(h) = with.frames.iter().position(|f| f == "other_hand") {
            for (d, p) in with.demos.iter_mut().zip(&plain.demos) {
                assert_eq!(d.frames[h].b, p.frames[h].b, "{task}");
                assert_ne!(
                    d.frames[h].a, p.frames[h].a,
                    "{task}: turned with the hand's q"
                );
                d.frames[h].a = p.frames[h].a.clone();
            }
        }
        assert_eq!(plain, with, "{task}: the positions and frames are the same");
    }
    let out = dir.join("planar.json");
    let o = skill(&["synth", "--dim", "2", "--orientation", "-o", s(&out)]);
    assert!(one_line_error(&o).contains("--dim 3"), "{o:?}");
    assert_eq!(o.status.code(), Some(2));
}
