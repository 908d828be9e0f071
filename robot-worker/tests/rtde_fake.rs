//! RTDE client against the fake UR5: handshake, recipe errors, streaming, reconnection, hang.
#![allow(clippy::unwrap_used)]

mod common;

use std::time::Duration;

use common::{fake, fake_with, with_timeout};
use robot_worker::fake::{Controller, FakeConfig, FakePorts, Fault};
use robot_worker::ur::arm::{self, RobotState};
use robot_worker::ur::rtde::wire::{FrameBuffer, Packet, PacketType, Value};
use robot_worker::ur::rtde::{Recipes, RtdeClient, RtdeConfig, RtdeError};
use robot_worker::ur::script::RegisterMap;

fn connect(fake: &robot_worker::fake::FakeUr5) -> Result<RtdeClient, RtdeError> {
    RtdeClient::connect(
        FakePorts::addr(fake.ports().rtde),
        RtdeConfig::default(),
        arm::recipes(RegisterMap::default()),
    )
}

#[test]
fn handshake_reads_the_controller_version_and_the_state() {
    with_timeout(20, || {
        let fake = fake();
        let client = connect(&fake).unwrap();
        let v = client.controller_version();
        assert_eq!((v.major, v.minor, v.bugfix), (5, 11, 1));
        let s = client.next_sample(0).unwrap();
        let state = RobotState::from_sample(&s, RegisterMap::default()).unwrap();
        assert_eq!(state.tcp_pose, FakeConfig::for_tests().start_pose);
        assert_eq!(
            state.robot_mode,
            robot_worker::ur::status::RobotMode::Running
        );
        assert!(!state.program_running);
    });
}

/// The error of a connection whose output recipe is `outputs`.
fn refused_outputs(fake: &robot_worker::fake::FakeUr5, outputs: &[&str]) -> RtdeError {
    let recipes = Recipes {
        outputs: outputs.iter().map(|s| s.to_string()).collect(),
        inputs: vec![],
    };
    RtdeClient::connect(
        FakePorts::addr(fake.ports().rtde),
        RtdeConfig::default(),
        recipes,
    )
    .err()
    .unwrap()
}

#[test]
fn a_misspelt_output_field_is_reported_as_not_found_by_name() {
    with_timeout(20, || {
        let err = refused_outputs(&fake(), &["timestamp", "actual_TCP_pos"]);
        assert!(
            matches!(&err, RtdeError::FieldNotFound { recipe: "output", field } if field == "actual_TCP_pos"),
            "{err}"
        );
        assert!(err.to_string().contains("actual_TCP_pos"));
    });
}

#[test]
fn fieldbus_registers_and_registers_owned_by_another_client_are_in_use() {
    with_timeout(20, || {
        let fake = fake_with(FakeConfig {
            fieldbus_registers: true,
            ..FakeConfig::for_tests()
        });
        let addr = FakePorts::addr(fake.ports().rtde);
        let low = Recipes {
            outputs: vec!["timestamp".into()],
            inputs: vec![vec!["input_int_register_3".into()]],
        };
        let err = RtdeClient::connect(addr, RtdeConfig::default(), low)
            .err()
            .unwrap();
        assert!(
            matches!(&err, RtdeError::FieldInUse { field } if field == "input_int_register_3"),
            "{err}"
        );
        let _first = connect(&fake).unwrap();
        let err = connect(&fake).err().unwrap();
        assert!(
            matches!(&err, RtdeError::FieldInUse { field } if field == "input_int_register_24"),
            "{err}"
        );
    });
}

#[test]
fn outputs_stream_at_125_hz_of_controller_time() {
    with_timeout(20, || {
        let fake = fake();
        let client = connect(&fake).unwrap();
        let mut last = client.next_sample(0).unwrap();
        let mut stamps = Vec::new();
        for _ in 0..40 {
            let s = client.next_sample(last.count).unwrap();
            let Some(Value::Double(t)) = s.get("timestamp") else {
                panic!("no timestamp")
            };
            stamps.push(t);
            last = s;
        }
        for w in stamps.windows(2) {
            let ticks = (w[1] - w[0]) / 0.008;
            assert!(
                ticks >= 0.999,
                "timestamps must increase by whole 8 ms ticks: {w:?}"
            );
            assert!((ticks - ticks.round()).abs() < 1e-6, "{w:?}");
        }
        // Mostly consecutive ticks: skipped ones only when this machine is busy.
        let span = (stamps[stamps.len() - 1] - stamps[0]) / 0.008;
        assert!(span < 39.0 * 4.0, "{span} ticks for 39 packages");
    });
}

#[test]
fn pause_stops_the_stream_and_resume_restarts_it() {
    with_timeout(20, || {
        let fake = fake();
        let client = connect(&fake).unwrap();
        client.next_sample(0).unwrap();
        client.pause().unwrap();
        std::thread::sleep(Duration::from_millis(100));
        let before = client.next_sample(0).unwrap().count;
        std::thread::sleep(Duration::from_millis(200));
        assert_eq!(
            client.next_sample(0).unwrap().count,
            before,
            "no packages while paused"
        );
        client.resume().unwrap();
        assert!(client.next_sample(before).unwrap().count > before);
    });
}

#[test]
fn a_dropped_connection_is_reported_and_reconnect_restores_the_stream() {
    with_timeout(30, || {
        let fake = fake();
        let mut client = connect(&fake).unwrap();
        client
            .send_inputs(
                0,
                &[
                    Value::Int32(7),
                    Value::Double(0.1),
                    Value::Double(0.2),
                    Value::Double(0.3),
                    Value::Double(0.4),
                    Value::Double(0.5),
                    Value::Double(0.6),
                ],
            )
            .unwrap();
        let n = client.next_sample(0).unwrap().count;
        fake.inject(Fault::DropConnections);
        let mut lost = None;
        for _ in 0..100 {
            match client.next_sample(n) {
                Ok(_) => std::thread::sleep(Duration::from_millis(5)),
                Err(e) => {
                    lost = Some(e);
                    break;
                }
            }
        }
        let lost = lost.unwrap();
        assert!(matches!(lost, RtdeError::StreamLost { .. }), "{lost}");
        client.reconnect().unwrap();
        assert!(client.next_sample(0).is_ok());
    });
}

#[test]
fn a_hung_controller_becomes_a_timeout_error() {
    with_timeout(20, || {
        let mut cfg = FakeConfig::for_tests();
        cfg.lifetime = Duration::from_secs(30);
        let fake = fake_with(cfg);
        let client = RtdeClient::connect(
            FakePorts::addr(fake.ports().rtde),
            RtdeConfig {
                stale_after: Duration::from_millis(200),
                ..RtdeConfig::default()
            },
            arm::recipes(RegisterMap::default()),
        )
        .unwrap();
        let n = client.next_sample(0).unwrap().count;
        fake.inject(Fault::Hang);
        std::thread::sleep(Duration::from_millis(400));
        let err = client.next_sample(n + 1000).err().unwrap();
        assert!(matches!(err, RtdeError::Timeout { .. }), "{err}");
        assert!(matches!(client.latest(), Err(RtdeError::Timeout { .. })));
    });
}

#[test]
fn an_out_of_range_robot_mode_is_an_error_naming_the_field() {
    with_timeout(20, || {
        let fake = fake();
        let client = connect(&fake).unwrap();
        fake.inject(Fault::OutOfRange);
        std::thread::sleep(Duration::from_millis(50));
        let s = client.next_sample(client.latest().unwrap().count).unwrap();
        let err = RobotState::from_sample(&s, RegisterMap::default()).unwrap_err();
        assert!(
            matches!(
                err,
                RtdeError::OutOfRange {
                    field: "robot_mode",
                    ..
                }
            ),
            "{err}"
        );
    });
}

#[test]
fn a_controller_without_protocol_v2_is_a_fatal_error() {
    with_timeout(20, || {
        let fake = fake_with(FakeConfig {
            protocol_v2: false,
            ..FakeConfig::for_tests()
        });
        let err = connect(&fake).err().unwrap();
        assert!(
            matches!(err, RtdeError::ProtocolVersionRefused { version: 2 }),
            "{err}"
        );
        assert!(err.is_configuration());
    });
}

#[test]
fn a_dropped_session_releases_its_registers_for_the_reconnect() {
    with_timeout(30, || {
        let fake = fake();
        let mut client = connect(&fake).unwrap();
        // Our old session still owns the registers while a second client tries them.
        assert!(matches!(
            connect(&fake).err().unwrap(),
            RtdeError::FieldInUse { .. }
        ));
        fake.inject(Fault::DropConnections);
        client.reconnect().unwrap();
        assert!(client.next_sample(0).is_ok());
    });
}

/// A CB3 fake (UR5, software 3.15.7).
fn cb3() -> robot_worker::fake::FakeUr5 {
    fake_with(FakeConfig {
        controller: Controller::Cb3,
        ..FakeConfig::for_tests()
    })
}

#[test]
fn out_of_the_box_no_register_is_owned() {
    with_timeout(20, || {
        let fake = fake();
        let low = Recipes {
            outputs: vec!["timestamp".into()],
            inputs: vec![vec!["input_int_register_3".into()]],
        };
        RtdeClient::connect(
            FakePorts::addr(fake.ports().rtde),
            RtdeConfig::default(),
            low,
        )
        .unwrap();
    });
}

#[test]
fn the_clock_follows_the_controller_500_hz_on_the_e_series_125_on_cb3() {
    with_timeout(20, || {
        let fast = RtdeConfig {
            frequency_hz: 500.0,
            ..RtdeConfig::default()
        };
        let fake = fake();
        let client = RtdeClient::connect(
            FakePorts::addr(fake.ports().rtde),
            fast.clone(),
            arm::recipes(RegisterMap::default()),
        )
        .unwrap();
        let mut last = client.next_sample(0).unwrap();
        let mut steps = Vec::new();
        for _ in 0..40 {
            let s = client.next_sample(last.count).unwrap();
            let (Some(Value::Double(t0)), Some(Value::Double(t1))) =
                (last.get("timestamp"), s.get("timestamp"))
            else {
                panic!("no timestamp")
            };
            steps.push((t1 - t0) / 0.002);
            last = s;
        }
        // Whole 2 ms ticks, consecutive ones unless this machine fell behind.
        assert!(
            steps
                .iter()
                .all(|k| *k > 0.999 && (k - k.round()).abs() < 1e-6),
            "{steps:?}"
        );
        assert!(steps.iter().any(|k| (k - 1.0).abs() < 1e-6), "{steps:?}");

        let fake = cb3();
        let err = RtdeClient::connect(
            FakePorts::addr(fake.ports().rtde),
            fast,
            arm::recipes(RegisterMap::default()),
        )
        .err()
        .unwrap();
        assert!(
            matches!(err, RtdeError::FrequencyTooHigh { max, .. } if max == 125.0),
            "{err}"
        );
        assert!(err.is_configuration());
        assert!(err.to_string().contains("at most 125"), "{err}");
    });
}

#[test]
fn an_e_series_field_is_not_found_on_a_cb3_by_name() {
    with_timeout(20, || {
        let err = refused_outputs(&cb3(), &["timestamp", "ft_raw_wrench"]);
        assert!(
            matches!(&err, RtdeError::FieldNotFound { field, .. } if field == "ft_raw_wrench"),
            "{err}"
        );
    });
}

/// Raw RTDE against the fake, with one frame buffer for the whole conversation.
struct Raw {
    stream: std::net::TcpStream,
    frames: FrameBuffer,
}

impl Raw {
    fn connect(fake: &robot_worker::fake::FakeUr5) -> Raw {
        let stream = std::net::TcpStream::connect(FakePorts::addr(fake.ports().rtde)).unwrap();
        stream
            .set_read_timeout(Some(Duration::from_secs(2)))
            .unwrap();
        Raw {
            stream,
            frames: FrameBuffer::default(),
        }
    }

    /// The next package of `kind`, skipping others.
    fn next(&mut self, kind: PacketType) -> Packet {
        use std::io::Read;
        let mut buf = [0u8; 4096];
        loop {
            while let Some(p) = self.frames.pop().unwrap() {
                if p.kind == kind.byte() {
                    return p;
                }
            }
            let n = self.stream.read(&mut buf).unwrap();
            assert!(n > 0, "the fake closed the connection");
            self.frames.push(&buf[..n]);
        }
    }

    fn request(&mut self, kind: PacketType, payload: Vec<u8>) -> Packet {
        use std::io::Write;
        let bytes = Packet::new(kind, payload).encode().unwrap();
        self.stream.write_all(&bytes).unwrap();
        self.next(kind)
    }
}

#[test]
fn a_trailing_comma_adds_no_field_and_protocol_1_still_works() {
    with_timeout(20, || {
        let fake = fake();
        let mut raw = Raw::connect(&fake);
        // Protocol 1: no frequency, and the reply carries the types alone.
        let v = raw.request(PacketType::RequestProtocolVersion, vec![0, 1]);
        assert_eq!(v.payload, vec![1]);
        let o = raw.request(PacketType::SetupOutputs, b"timestamp,actual_q,".to_vec());
        assert_eq!(String::from_utf8(o.payload).unwrap(), "DOUBLE,VECTOR6D");
        assert_eq!(raw.request(PacketType::Start, vec![]).payload, vec![1]);
        // Protocol 1 data packages have no recipe id: 8 + 48 bytes.
        assert_eq!(raw.next(PacketType::DataPackage).payload.len(), 8 + 48);
    });
}
