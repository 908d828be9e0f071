//! Our dashboard and gripper clients against replies of real controllers (`tests/fixtures/`,
//! see its README): each conversation is replayed byte for byte by a server on loopback, and
//! every line our client sends must be the one the conversation has.
#![allow(clippy::unwrap_used)]

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpListener};
use std::path::PathBuf;
use std::thread::{self, JoinHandle};
use std::time::Duration;

use robot_worker::gripper::{Gripper, GripperConfig, ObjectStatus};
use robot_worker::ur::dashboard::{Dashboard, UnlockReply};
use robot_worker::ur::status::{RobotMode, SafetyStatus};

enum Step {
    /// The client sends this line.
    Expect(String),
    /// The server sends these bytes.
    Send(Vec<u8>),
}

fn load(name: &str) -> Vec<Step> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name);
    let text = std::fs::read_to_string(&path).unwrap();
    text.lines()
        .filter_map(|l| {
            if let Some(cmd) = l.strip_prefix("> ") {
                Some(Step::Expect(cmd.to_owned()))
            } else {
                l.strip_prefix("< ")
                    .map(|r| Step::Send(r.replace("\\n", "\n").into_bytes()))
            }
        })
        .collect()
}

/// Serves one conversation to one client; the handle returns what went differently.
fn replay(name: &str) -> (SocketAddr, JoinHandle<Vec<String>>) {
    let steps = load(name);
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    let h = thread::spawn(move || {
        let (mut s, _) = l.accept().unwrap();
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let mut r = BufReader::new(s.try_clone().unwrap());
        let mut wrong = Vec::new();
        for step in steps {
            match step {
                Step::Send(bytes) => s.write_all(&bytes).unwrap(),
                Step::Expect(want) => {
                    let mut line = String::new();
                    r.read_line(&mut line).unwrap();
                    if line.trim_end_matches('\n') != want {
                        wrong.push(format!("sent {line:?}, the conversation has {want:?}"));
                    }
                }
            }
        }
        wrong
    });
    (addr, h)
}

fn dashboard_conversation(file: &str, remote: Option<bool>, safety: SafetyStatus) {
    let (addr, server) = replay(file);
    let mut d = Dashboard::connect(addr, Duration::from_secs(2)).unwrap();
    assert_eq!(d.is_in_remote_control().unwrap(), remote, "{file}");
    assert_eq!(d.robot_mode().unwrap(), RobotMode::Running, "{file}");
    assert_eq!(d.safety_status().unwrap(), safety, "{file}");
    let (state, _) = d.program_state().unwrap();
    let running = d.running().unwrap();
    assert_eq!(
        running,
        state == "PLAYING",
        "{file}: `running` and `programState` disagree"
    );
    let unlock = d.unlock_protective_stop().unwrap();
    let load = d.load("equiloop.urp");
    d.close_safety_popup().unwrap();
    assert_eq!(server.join().unwrap(), Vec::<String>::new(), "{file}");
    match (file, unlock, load) {
        ("dashboard-e-series-5.11.txt", UnlockReply::TooEarly, Err(_)) => {}
        ("dashboard-cb3-3.15.txt", UnlockReply::Released, Ok(())) => {}
        (f, u, l) => panic!("{f}: unlock {u:?}, load {l:?}"),
    }
}

#[test]
fn the_dashboard_client_reads_an_e_series_conversation() {
    dashboard_conversation(
        "dashboard-e-series-5.11.txt",
        Some(true),
        SafetyStatus::Normal,
    );
}

#[test]
fn the_dashboard_client_reads_a_cb3_conversation() {
    dashboard_conversation("dashboard-cb3-3.15.txt", None, SafetyStatus::ProtectiveStop);
}

#[test]
fn the_gripper_client_reads_urcap_replies_that_end_in_no_newline() {
    let (addr, server) = replay("urcap-2f85.txt");
    let t0 = std::time::Instant::now();
    let mut g = Gripper::connect(GripperConfig::new(addr)).unwrap();
    assert_eq!(g.get("STA").unwrap(), 3);
    g.move_to(255, 255, 150).unwrap();
    assert_eq!(g.wait_stopped().unwrap(), ObjectStatus::ContactClosing);
    assert_eq!(g.position().unwrap(), 228);
    assert_eq!(g.get("FLT").unwrap(), 0);
    assert_eq!(server.join().unwrap(), Vec::<String>::new());
    assert!(t0.elapsed() < Duration::from_secs(1), "{:?}", t0.elapsed());
}
