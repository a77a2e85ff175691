//! Orientation (issue 26) and data directories: the store keeps demos and models as the files'
//! JSON (`Demo`, `ModelFile`), not as wire messages, so the wire's new versions leave its form
//! as it was; the orientation keys (`q`, `mu_q`) are optional in it.

use super::*;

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
