//! `skillspring-mujoco`: work in progress (issue 24).

fn main() {
    eprintln!("skillspring-mujoco: not built yet");
    std::process::exit(2);
}
