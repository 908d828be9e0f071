//! Timings of the camera path: rendering one fake depth frame and fusing the two configured
//! cameras into the 128×128 observation (back-projection, bin crop and fake floor, max per
//! cell, hole filling, fingers), at two camera resolutions. Prints a table.
//!
//! `cargo run -p robot-worker --example fusion_timings`

use std::time::{Duration, Instant};

use anyhow::Context;
use heightmap::View;
use robot_worker::camera::{CameraSource, Crop, GripperView, fuse_observation};
use robot_worker::config::RobotConfig;
use robot_worker::fake::cameras::FakeCameras;
use robot_worker::fake::{FakeBlock, FakeConfig, FakeUr5};
use robot_worker::task::env::{FINGERS, SIDE};

fn median_ms(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> anyhow::Result<()> {
    let cfg = RobotConfig::from_toml_str(include_str!("../../deploy/robot.toml"))
        .context("parsing deploy/robot.toml")?;
    let fake = FakeUr5::start(FakeConfig {
        block: Some(FakeBlock {
            center: [-0.45, -0.25],
            size: 0.04,
        }),
        start_pose: [-0.5, -0.2, 0.1, std::f64::consts::PI, 0.0, 0.0],
        ..FakeConfig::for_tests()
    })
    .context("starting the fake")?;
    let view = View::new(0.3, SIDE);
    let crop = Crop::of_bin(&cfg.bins[0], cfg.env.floor_z);
    let gripper = GripperView {
        position: [-0.5, -0.2, 0.1],
        yaw: 0.0,
        finger_offset_m: 0.0425,
    };
    println!("| camera side (px) | render 1 frame (ms, median) | fuse 2 frames (ms, median) |");
    println!("|---|---|---|");
    for side in [200, 480] {
        let mut cams = FakeCameras::new(fake.scene(), side);
        let (mut render, mut fuse) = (Vec::new(), Vec::new());
        for _ in 0..7 {
            let t = Instant::now();
            let frames = cfg
                .cameras
                .iter()
                .map(|c| cams.newest(c, Duration::from_secs(1)))
                .collect::<Result<Vec<_>, _>>()?;
            render.push(t.elapsed().as_secs_f64() * 1e3 / frames.len() as f64);
            let t = Instant::now();
            let map = fuse_observation(&view, &gripper, &crop, &FINGERS, &frames)?;
            fuse.push(t.elapsed().as_secs_f64() * 1e3);
            assert_eq!(map.len(), SIDE * SIDE);
        }
        println!(
            "| {side} | {:.1} | {:.1} |",
            median_ms(render),
            median_ms(fuse)
        );
    }
    Ok(())
}
