//! assets/panda.urdf as ROS tools read it: urdfdom (`check_urdf`, Debian's
//! liburdfdom-tools, which .ci/run installs) accepts only `version="1.0"`.

mod common;

use std::process::Command;

const URDF: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/panda.urdf");

#[test]
fn the_robot_element_declares_urdf_version_1_0() {
    let text = std::fs::read_to_string(URDF).unwrap();
    let robot = text
        .split("<robot")
        .nth(1)
        .and_then(|rest| rest.split('>').next())
        .expect("a <robot> element");
    // urdfdom refuses any other version (or accepts none, which means 1.0).
    assert!(
        !robot.contains("version") || robot.contains("version=\"1.0\""),
        "<robot{robot}>"
    );
}

#[test]
fn urdfdom_parses_the_built_in_robot() {
    let Ok(out) = Command::new("check_urdf").arg(URDF).output() else {
        common::say_skipped(
            "check_urdf not found (install Debian's liburdfdom-tools; .ci/run does)",
        );
        return;
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("Successfully Parsed XML"),
        "check_urdf {URDF}:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The whole chain to the holder, as robct's model has it.
    for link in ["panda_link0", "panda_link8", "holder"] {
        assert!(stdout.contains(link), "{link} missing:\n{stdout}");
    }
}
