//! `robot-worker camera-bridge` with camera sources that are real processes: the synthetic
//! camera of `deploy/cameras/` (Python, writing EQDF frames) renders `deploy/robot.toml`'s two
//! cameras over a floor with a cube; the bridge publishes the frames on the bus, the worker's
//! `BusCameras` reads them, and the fused height map shows the cube where it stands. A source
//! that writes something else, or has no command, stops the bridge with the reason; stopping
//! the bridge ends sources that run under a shell of their own.
#![allow(clippy::unwrap_used)]

mod common;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use common::with_timeout;
use heightmap::View;
use robot_worker::camera::bridge::{BridgeError, BusCameras};
use robot_worker::camera::sidecar::{SidecarError, SourceFailure, read_frame, run_sidecar_bridge};
use robot_worker::camera::{CameraSource, Crop, fuse_scene};
use robot_worker::config::RobotConfig;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The deployed robot configuration with every camera's `source` set by `source(name)`.
fn config_with(source: impl Fn(&str) -> Option<String>) -> RobotConfig {
    let mut cfg = RobotConfig::load(&root().join("deploy/robot.toml")).unwrap();
    for cam in &mut cfg.cameras {
        cam.source = source(&cam.name);
    }
    cfg.check().unwrap();
    cfg
}

/// The bridge on its own thread; set the flag to stop it.
fn start_bridge(
    run: &str,
    cfg: &RobotConfig,
) -> (
    Arc<AtomicBool>,
    std::thread::JoinHandle<Result<u64, BridgeError>>,
) {
    let stop = Arc::new(AtomicBool::new(false));
    let (run, cams, flag) = (run.to_string(), cfg.cameras.clone(), stop.clone());
    let handle = std::thread::spawn(move || run_sidecar_bridge(&run, &cams, &flag));
    (stop, handle)
}

/// The left bin's centre, a 5 cm cube.
const CUBE: &str = "--cube=-0.5,-0.2,0.05";

/// One frame of `synthetic.py` run by hand, its pose read from `deploy/robot.toml`.
fn by_hand(camera: &str) -> Vec<f32> {
    let out = std::process::Command::new("python3")
        .arg(root().join("deploy/cameras/synthetic.py"))
        .arg("--config")
        .arg(root().join("deploy/robot.toml"))
        .args(["--camera", camera, CUBE, "--frames", "1"])
        .env_remove("EQUILOOP_CAMERA_ROTATION")
        .env_remove("EQUILOOP_CAMERA_POSITION")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    read_frame(&mut out.stdout.as_slice()).unwrap().unwrap().1
}

#[test]
fn synthetic_cameras_reach_the_worker_and_fuse_into_the_scene() {
    with_timeout(60, || {
        let script = root().join("deploy/cameras/synthetic.py");
        let floor_z = RobotConfig::load(&root().join("deploy/robot.toml"))
            .unwrap()
            .env
            .floor_z;
        // A 5 cm cube on the left bin's centre; the camera's name and pose come from the
        // bridge's environment, not a config. The trailing `; exit` keeps `sh` as the parent
        // of python, as a real wrapper would.
        let cfg = config_with(|_| {
            Some(format!(
                "python3 {} --floor-z={floor_z} {CUBE} --fps 20; exit",
                script.display()
            ))
        });
        let run = format!("sidecar-{}", std::process::id());
        let (stop, bridge) = start_bridge(&run, &cfg);
        let mut cams = BusCameras::open(&run).unwrap();
        let mut frames = Vec::new();
        for cam in &cfg.cameras {
            let first = cams.newest(cam, Duration::from_secs(20)).unwrap();
            let next = cams.newest(cam, Duration::from_secs(5)).unwrap();
            first.check_against(cam).unwrap();
            assert!(next.header.sequence > first.header.sequence);
            assert!(next.header.timestamp_ns > first.header.timestamp_ns);
            assert_eq!(next.header.intrinsics.width, 160);
            // Equal up to one millimetre step: the environment carries f32 numbers, the TOML
            // has 8 digits, and a pixel at a rounding boundary may round the other way.
            let hand = by_hand(&cam.name);
            let worst = next
                .depth()
                .iter()
                .zip(&hand)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            assert!(
                hand.len() == next.depth().len() && worst <= 0.0011,
                "{}: the pose in the bridge's environment renders another image than \
                 robot.toml's (off by up to {worst} m)",
                cam.name
            );
            frames.push(next);
        }

        // The gripper 20 cm over the floor, above the cube: depth below it 0.15 on the cube's
        // top, 0.20 on the floor (u16 millimetres from the source).
        let left = &cfg.bins[0];
        let gripper = [left.center[0] as f32, left.center[1] as f32, 0.10];
        let view = View::new(0.3, 32);
        let crop = Crop::of_bin(left, cfg.env.floor_z);
        let depth = fuse_scene(&view, gripper, &crop, &frames).unwrap();
        let (mut floor, mut floor_ok) = (0, 0);
        for row in 0..view.side {
            for col in 0..view.side {
                let (dx, dy) = view.pixel_offset(row, col);
                let d = depth[row * view.side + col];
                if dx.abs().max(dy.abs()) < 0.015 {
                    assert!((d - 0.15).abs() < 0.005, "cube top at ({dx}, {dy}): {d}");
                } else if dx.abs().max(dy.abs()) > 0.045 {
                    floor += 1;
                    floor_ok += usize::from((d - 0.20).abs() < 0.005);
                }
            }
        }
        assert!(
            floor_ok * 100 >= floor * 95,
            "{floor_ok} of {floor} floor pixels at 0.20"
        );

        stop.store(true, Ordering::Relaxed);
        let published = bridge.join().unwrap().unwrap();
        assert!(published >= 4, "{published}");
    });
}

#[test]
fn a_source_that_writes_no_frames_stops_the_bridge_with_the_reason() {
    with_timeout(60, || {
        let cfg = config_with(|name| {
            Some(if name == "kinect" {
                "echo camera ready".into()
            } else {
                "sleep 100".into()
            })
        });
        let (_stop, bridge) = start_bridge(&format!("sidecar-bad-{}", std::process::id()), &cfg);
        let err = bridge.join().unwrap().unwrap_err();
        match &err {
            BridgeError::Source {
                camera,
                failures,
                failure,
            } => {
                assert_eq!(camera, "kinect");
                assert_eq!(*failures, robot_worker::camera::sidecar::MAX_FAILURES);
                assert!(
                    matches!(failure.as_ref(), SourceFailure::Output { error: SidecarError::Magic { got }, .. } if got == b"came"),
                    "{failure}"
                );
            }
            other => panic!("{other}"),
        }
        let msg = err.to_string();
        assert!(
            msg.contains("kinect") && msg.contains("not an EQDF frame"),
            "{msg}"
        );

        let none = config_with(|name| (name != "structure").then(|| "sleep 100".into()));
        let err =
            run_sidecar_bridge("sidecar-none", &none.cameras, &AtomicBool::new(false)).unwrap_err();
        assert!(
            matches!(&err, BridgeError::NoSource { camera } if camera == "structure"),
            "{err}"
        );
    });
}
