//! Links the binaries and tests to the MuJoCo library where mujoco-rs found it
//! (`MUJOCO_DYNAMIC_LINK_DIR`, set by the workspace's .cargo/config.toml to the `mujoco`
//! wheel's library in .venv), so that they run without LD_LIBRARY_PATH.

fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        let dir = std::fs::canonicalize(&dir).unwrap_or_else(|_| dir.into());
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", dir.display());
    }
}
